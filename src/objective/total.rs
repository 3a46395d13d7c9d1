//! The weighted Pose-to-IWE objective of one window (REFERENCE.md §8):
//! L = λ_CM·L_CM + λ_edge·L_edge + λ_smooth·L_smooth + λ_contour·L_contour + λ_kp·L_kp, each term reported
//! separately, any term switched off by a zero weight, with ∂L/∂φ₀ and ∂L/∂φ₁.
//!
//! Presets: `paper` (λ_CM 3 on −Var, λ_edge 0.2, λ_smooth 0.1, IWE-to-vertex with squared
//! distances, paper smoothness) and `reference-code` (3 on −Var — the code's "−3 on +Var" —,
//! 0.05, 0.2, unsquared edge distances, the code's smoothness). The window's events are capped
//! at `event_cap` when its [`FitWindow`] is made.

use hand_model::{HandJacobian, HandOutput, HandParams, NUM_PARAMS};

use super::cm::{cm_in, CmScratch, CmValue, Voting};
use super::contour::{contour_loss_from, contour_pairs, contour_rows, ContourConfig, ContourPairs};
use super::edge::{
    correspondences, correspondences_sparse, edge_loss_from, edge_loss_with_gradient, edge_residuals, Correspondence, DepthAt, EdgeConfig,
    EdgeForm, VertexDepth,
};
use super::keypoints::{keypoint_loss_from, keypoint_rows, KeypointConfig};
use super::smooth::{smooth_residuals, smooth_with_gradient, GroupScale, SmoothForm};
use crate::flow::baselines::BaselineFlow;
use crate::flow::mesh::{MeshFlow, MeshFlowConfig, SIDES};
use crate::flow::{FlowField, FlowRepr};
use crate::interp::{samples_paper, samples_reference, RotationSpace};
use crate::iwe::{Focus, Iwe, SparseIwe, Warp};
use crate::raster::{rasterize_into, Raster};
use crate::window::FitWindow;

/// Objective settings (serde: the config file users edit).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObjectiveConfig {
    /// λ_CM (on −focus).
    pub lambda_cm: f64,
    /// λ_edge.
    pub lambda_edge: f64,
    /// λ_smooth.
    pub lambda_smooth: f64,
    /// λ_contour: the occluding contour against the latest events ([`super::contour`]; 0 in
    /// every preset).
    pub lambda_contour: f64,
    /// λ_kp: the detected keypoints' reprojection error ([`super::keypoints`]; read only for a
    /// window that carries detections, [`FitWindow::with_detections`]).
    pub lambda_keypoints: f64,
    /// Keypoint term settings.
    pub keypoints: KeypointConfig,
    /// λ_pose: a pull of φ₁'s articulation and shape towards the mean hand, L_pose = Σ w_i φ₁,i²
    /// with the quadratic prior's weights on those two groups (1/45 per articulation angle, 0.02
    /// per β). With the keypoint term it resolves what 2-D keypoints leave free (a finger's bend
    /// towards or away from the camera), which a prior towards the previous frame passes on.
    pub lambda_pose: f64,
    /// Focus measure of the CM term.
    pub focus: Focus,
    /// Edge term settings.
    pub edge: EdgeConfig,
    /// Contour term settings.
    pub contour: ContourConfig,
    /// Smoothness form.
    pub smooth: SmoothForm,
    /// Multipliers of the smoothness weights per group: translation, global rotation,
    /// articulation, shape (all 1: the form as published).
    pub smooth_scale: GroupScale,
    /// Mesh-flow samples c_k.
    pub samples: Vec<f64>,
    /// The flow the CM term warps by (mesh, or a baseline for the comparison study).
    pub flow: FlowRepr,
    /// Slerp space.
    pub rotation_space: RotationSpace,
    /// At most this many events per window (seeded uniform subsample beyond).
    pub event_cap: usize,
    /// Seed of the subsample (and of the dither).
    pub seed: u64,
    /// Warp each event from a seeded uniform position within its pixel instead of its centre
    /// ([`crate::iwe::dither`]), for the CM term's IWEs (and the paper edge form when it reads
    /// the CM term's forward IWE). Off in every preset (the paper's objective); it removes the
    /// objective's cusp at zero motion, where fits from a held start stop (docs/RESULTS.md, "Why the presets are what they are").
    pub dither: bool,
    /// The CM term's IWE grid: cells of s × s pixels (1: the pixel grid, every preset). Each
    /// warped position x′ votes at x′/s, and the focus is taken over the coarse image, weighted
    /// by its cell count over the image's pixel count. A coarser grid gathers the votes of few
    /// events (a capped window) into fewer, fuller cells: a smoother contrast with a wider basin
    /// (docs/PERFORMANCE.md, "Fitting").
    pub iwe_scale: usize,
}

/// The default is the `fit` preset (what `fit`, `track` and `refine` use); a config file's
/// `[fit.objective]` table fills what it leaves out from it.
impl Default for ObjectiveConfig {
    fn default() -> Self {
        Self::fit()
    }
}

impl ObjectiveConfig {
    /// The paper's weights and forms.
    pub fn paper() -> Self {
        Self {
            lambda_cm: 3.0,
            lambda_edge: 0.2,
            lambda_smooth: 0.1,
            lambda_contour: 0.0,
            lambda_keypoints: 1.0,
            keypoints: KeypointConfig::default(),
            lambda_pose: 0.0,
            focus: Focus::Variance,
            edge: EdgeConfig::default(),
            contour: ContourConfig::default(),
            smooth: SmoothForm::Paper,
            smooth_scale: [1.0; 4],
            samples: samples_paper(4),
            flow: FlowRepr::Mesh,
            rotation_space: RotationSpace::Full,
            event_cap: 10_000,
            seed: 0,
            dither: false,
            iwe_scale: 1,
        }
    }

    /// The reference code's weights and forms.
    pub fn reference_code() -> Self {
        Self {
            lambda_cm: 3.0,
            lambda_edge: 0.05,
            lambda_smooth: 0.2,
            edge: EdgeConfig { form: EdgeForm::IweToVertexReference, ..EdgeConfig::default() },
            smooth: SmoothForm::ReferenceCode,
            samples: samples_reference(),
            rotation_space: RotationSpace::Offsets,
            ..Self::paper()
        }
    }

    /// For fitting φ₁ directly (no network): λ_CM 3 on the paper's variance, no edge term, the
    /// quadratic motion prior ([`SmoothForm::Quadratic`], the reference code's weighted squares
    /// without the sigmoid) with λ 10, and the reference code's 4 mesh-flow samples (cheaper
    /// than the paper's 5 and as accurate here). The paper's weights are for weakly supervising a
    /// network: fitted directly, its edge term is driven below its ground-truth value by
    /// contorting the fingers onto bright IWE pixels, and its sigmoid-bounded smoothness lets
    /// contrast maximisation pull translation and rotation away (event collapse).
    /// docs/RESULTS.md ("The loss ablation", "Why the presets are what they are") has the measurements.
    pub fn fit() -> Self {
        Self { lambda_edge: 0.0, lambda_smooth: 10.0, smooth: SmoothForm::Quadratic, samples: samples_reference(), ..Self::paper() }
    }

    /// For fitting φ₁ from φ₀ itself (the study's default row): the `fit` preset with a weak
    /// motion prior — λ 0.1, ten times heavier on the articulation and the shape, whose motion
    /// the events show least — and the events dithered within their pixels (a fit started at
    /// φ₀ is at zero motion, the contrast's cusp without the dither). Started at the ground
    /// truth it stays within ≈ 1.3 mm where λ 10 drifts 7 mm towards φ₀, and from φ₀ it ends at
    /// 0.68× the error of holding φ₀ (docs/RESULTS.md, "The σ-noise study").
    pub fn events() -> Self {
        Self { lambda_smooth: 0.1, smooth_scale: [1.0, 1.0, 10.0, 10.0], dither: true, ..Self::fit() }
    }

    /// A preset by name (`paper`, `reference-code`, `fit`, `events`).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "fit" => Some(Self::fit()),
            "events" => Some(Self::events()),
            "reference-code" | "reference" => Some(Self::reference_code()),
            _ => None,
        }
    }

    /// The mesh-flow settings of this objective.
    pub fn flow_config(&self) -> MeshFlowConfig {
        MeshFlowConfig { samples: self.samples.clone(), space: self.rotation_space }
    }
}

/// The groups L_pose weighs (translation, global rotation, articulation, shape).
const POSE_PRIOR_SCALE: GroupScale = [0.0, 0.0, 1.0, 1.0];

/// Each term's value (unweighted) and the weighted total.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Terms {
    /// L_CM = −(f_fw + f_bw).
    pub cm: f64,
    /// Focus of the forward IWE.
    pub focus_fw: f64,
    /// Focus of the backward IWE.
    pub focus_bw: f64,
    /// L_edge (px² for the squared forms).
    pub edge: f64,
    /// Number of edge correspondences.
    pub edge_pairs: usize,
    /// L_smooth.
    pub smooth: f64,
    /// L_contour (px², Cauchy).
    #[serde(default)]
    pub contour: f64,
    /// Contour vertices plus data→model pairs.
    #[serde(default)]
    pub contour_pairs: usize,
    /// L_kp (Cauchy on σ-normalised squared reprojection errors; 0 without detections).
    #[serde(default)]
    pub keypoints: f64,
    /// L_pose.
    #[serde(default)]
    pub pose: f64,
    /// λ_CM L_CM + λ_edge L_edge + λ_smooth L_smooth + λ_contour L_contour + λ_kp L_kp.
    pub total: f64,
}

/// Buffers of the objective, reused across evaluations: a solver evaluates the same window
/// many times, and with a scratch kept between calls nothing is allocated and no image is swept
/// (the mesh flow is written over the hand's box, the IWEs only where events vote).
#[derive(Debug, Clone)]
pub struct ObjectiveScratch {
    flow: MeshFlow,
    cm: CmScratch,
    edge_iwe: SparseIwe,
    tt: Vec<f64>,
    event_flow: Vec<[f64; 2]>,
    /// The edge IWE's events' sub-pixel offsets.
    edge_offset: Vec<[f64; 2]>,
    /// The last evaluation's edge correspondences.
    corr: Vec<Correspondence>,
    /// The last evaluation's λ_CM ∂L_CM/∂φ₁.
    cm_grad1: [f64; NUM_PARAMS],
    /// Whether `corr` is held (not re-chosen) by the next evaluations.
    frozen: bool,
    /// Whether the last evaluation ran the CM term (its IWEs are current).
    cm_evaluated: bool,
    /// The last evaluation's baseline flow, when the CM term warped by one.
    baseline: Option<BaselineFlow>,
    /// Whether the mesh flow is computed over the hand's whole box (for images of it) rather
    /// than only at the events' pixels, which is all the terms read.
    dense_flow: bool,
    /// The events' pixels (y·W + x, one per event).
    event_pixels: Vec<u32>,
    /// Whether ∂L/∂φ₀ is computed (a fit holding φ₀ does not need it).
    phi0_gradient: bool,
    /// φ₁'s depth at its vertices' pixels, for the edge term's visibility.
    vertex_depth: VertexDepth,
    /// The smoothness term's reference, when it is not φ₀ ([`Self::centre_prior_on`]).
    prior_centre: Option<HandParams>,
    /// The last evaluation's contour pairs (held with the edge correspondences).
    contour: ContourPairs,
    /// φ₁'s forward pass for the contour term.
    contour_out: HandOutput,
    /// φ₁'s forward pass and Jacobian for the keypoint term.
    keypoint_out: HandOutput,
    keypoint_jac: HandJacobian,
    /// … and its raster.
    contour_raster: Raster,
}

impl Default for ObjectiveScratch {
    fn default() -> Self {
        Self {
            flow: MeshFlow::default(),
            cm: CmScratch::default(),
            edge_iwe: SparseIwe::default(),
            tt: vec![],
            event_flow: vec![],
            edge_offset: vec![],
            corr: vec![],
            cm_grad1: [0.0; NUM_PARAMS],
            frozen: false,
            cm_evaluated: false,
            baseline: None,
            dense_flow: false,
            event_pixels: vec![],
            phi0_gradient: true,
            vertex_depth: VertexDepth::default(),
            prior_centre: None,
            contour: ContourPairs::default(),
            contour_out: HandOutput::default(),
            keypoint_out: HandOutput::default(),
            keypoint_jac: HandJacobian::default(),
            contour_raster: Raster::default(),
        }
    }
}

impl ObjectiveScratch {
    /// A scratch whose evaluations compute the mesh flow over the hand's whole box, so that
    /// [`Self::images`] holds a complete flow image (for logging; the terms' values and
    /// gradients are the same either way).
    pub fn with_dense_flow() -> Self {
        Self { dense_flow: true, ..Self::default() }
    }

    /// A scratch for a fit that holds φ₀: its evaluations return ∂L/∂φ₀ as zeros and skip
    /// the work only it needs (the φ₀ mesh's vertex–Jacobian product); ∂L/∂φ₁ is the same.
    pub fn holding_phi0() -> Self {
        Self { phi0_gradient: false, ..Self::default() }
    }

    /// λ_CM ∂L_CM/∂φ₁ of the last evaluation (what a solver's curvature estimate for the CM
    /// term is built from).
    pub fn cm_gradient_1(&self) -> &[f64; NUM_PARAMS] {
        &self.cm_grad1
    }

    /// The last evaluation's forward and backward IWEs (t_ref = 1, 0) and the flow they were
    /// warped by, when it ran the CM term (a mesh flow is valid inside the hand's box with
    /// [`Self::with_dense_flow`], otherwise only at the events' pixels; the images everywhere).
    pub fn images(&self) -> Option<(&Iwe, &Iwe, &FlowField)> {
        let [fw, bw] = &self.cm.iwe;
        let flow = self.baseline.as_ref().map_or(self.flow.field(), |b| &b.field);
        (fw.iwe.width > 0 && self.cm_evaluated).then_some((&fw.iwe, &bw.iwe, flow))
    }

    /// The last evaluation's edge correspondences.
    pub fn correspondences(&self) -> &[Correspondence] {
        &self.corr
    }

    /// The last evaluation's contour vertices and data→model pairs.
    pub fn contour_pairs(&self) -> &ContourPairs {
        &self.contour
    }

    /// Holds `corr` as the edge correspondences of the following evaluations, and the last
    /// evaluation's contour pairs (ICP-style: both terms become smooth functions of φ₁), until
    /// [`Self::release`].
    pub fn hold_correspondences(&mut self, corr: Vec<Correspondence>) {
        self.corr = corr;
        self.frozen = true;
    }

    /// Whether correspondences are held ([`Self::hold_correspondences`]) until a release.
    pub fn holds_correspondences(&self) -> bool {
        self.frozen
    }

    /// Lets the following evaluations choose their correspondences again.
    pub fn release(&mut self) {
        self.frozen = false;
    }

    /// Centres the smoothness term of the following evaluations on `c` instead of φ₀:
    /// L_smooth(c, φ₁) with c held (∂L_smooth/∂φ₀ = 0). With `c` at or towards an absolute
    /// prediction of φ₁ (a network's, [`crate::solve::PriorCentre::Start`]) the prior pulls
    /// towards it rather than only towards an estimated φ₀. `None`: φ₀ again.
    pub fn centre_prior_on(&mut self, c: Option<HandParams>) {
        self.prior_centre = c;
    }

    /// The smoothness term's centre when it is not φ₀ ([`Self::centre_prior_on`]).
    pub fn prior_centre(&self) -> Option<HandParams> {
        self.prior_centre
    }
}

/// The Gauss–Newton Hessian w.r.t. φ₁ of λ_edge L_edge + λ_smooth L_smooth + λ_contour
/// L_contour + λ_kp L_kp at φ₁ with frozen correspondences: 2 λ_edge J_eᵀJ_e + 2 λ_smooth σ′
/// diag(w) + 2 λ Σ rowᵀrow for the contour and keypoint terms, row-major 61×61 (see
/// [`edge_residuals`], [`smooth_residuals`], [`contour_rows`], [`keypoint_rows`]); `centre` is the smoothness term's reference (φ₀, or the centre of
/// [`ObjectiveScratch::centre_prior_on`]).
pub fn gauss_newton_1(
    win: &FitWindow<'_>,
    centre: &HandParams,
    p1: &HandParams,
    (corr, contour): (&[Correspondence], &ContourPairs),
    cfg: &ObjectiveConfig,
) -> Vec<f64> {
    let (model, cam) = (win.model, &win.camera);
    let n = NUM_PARAMS;
    let mut h = vec![0.0; n * n];
    let mut add_rows = |rows: &[[f64; NUM_PARAMS]], lambda: f64| {
        for row in rows {
            for a in 0..n {
                if row[a] == 0.0 {
                    continue;
                }
                let f = 2.0 * lambda * row[a];
                for b in 0..n {
                    h[a * n + b] += f * row[b];
                }
            }
        }
    };
    let with_edge = cfg.lambda_edge != 0.0 && !corr.is_empty();
    let with_contour = cfg.lambda_contour != 0.0 && !contour.is_empty();
    let detections = win.detections().filter(|_| cfg.lambda_keypoints != 0.0);
    if with_edge || with_contour || detections.is_some() {
        let (out, jac) = model.forward_with_jacobian(p1);
        if let Some(det) = detections {
            add_rows(&keypoint_rows(cam, (&out, &jac), det, &cfg.keypoints), cfg.lambda_keypoints);
        }
        if with_edge {
            add_rows(&edge_residuals(cam, &out.vertices, &jac, corr, cfg.edge.form).1, cfg.lambda_edge);
        }
        if with_contour {
            add_rows(&contour_rows(cam, &out.vertices, &jac, contour, win.edge_map(&cfg.contour), &cfg.contour), cfg.lambda_contour);
        }
    }
    if cfg.lambda_smooth != 0.0 {
        let (_, jd, outer) = smooth_residuals(centre, p1, cfg.smooth, &cfg.smooth_scale);
        for a in 0..n {
            h[a * n + a] += 2.0 * cfg.lambda_smooth * outer * jd[a] * jd[a];
        }
    }
    if cfg.lambda_pose != 0.0 {
        let (_, jd, _) = smooth_residuals(&HandParams::zeros(), p1, SmoothForm::Quadratic, &POSE_PRIOR_SCALE);
        for a in 0..n {
            h[a * n + a] += 2.0 * cfg.lambda_pose * jd[a] * jd[a];
        }
    }
    h
}

/// The objective of the window `win` between its φ₀ and `p1`, and its gradients ∂L/∂φ₀, ∂L/∂φ₁.
pub fn objective_with_gradient(
    win: &FitWindow<'_>,
    p1: &HandParams,
    cfg: &ObjectiveConfig,
) -> (Terms, [f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
    objective_with_gradient_in(&mut ObjectiveScratch::default(), win, p1, cfg)
}

/// [`objective_with_gradient`] with reused buffers.
pub fn objective_with_gradient_in(
    sc: &mut ObjectiveScratch,
    win: &FitWindow<'_>,
    p1: &HandParams,
    cfg: &ObjectiveConfig,
) -> (Terms, [f64; NUM_PARAMS], [f64; NUM_PARAMS]) {
    let (model, cam, t0, t1, p0) = (win.model, &win.camera, win.t0, win.t1, &win.p0);
    let w = win.events();
    let (mut g0, mut g1) = ([0.0; NUM_PARAMS], [0.0; NUM_PARAMS]);
    let add = |g: &mut [f64; NUM_PARAMS], d: &[f64; NUM_PARAMS], s: f64| g.iter_mut().zip(d).for_each(|(a, b)| *a += s * b);
    // The mesh flow: for the CM term (unless it warps by a baseline) and the edge term.
    let needs_flow = (cfg.lambda_cm != 0.0 && cfg.flow == FlowRepr::Mesh) || cfg.lambda_edge != 0.0;
    if needs_flow && sc.dense_flow {
        sc.flow.compute_into(model, cam, p0, p1, &cfg.flow_config());
    } else if needs_flow {
        // Every term reads the flow at the events' pixels only (the pixel set drops repeats).
        let width = cam.width;
        sc.event_pixels.clear();
        sc.event_pixels.extend((0..w.len()).map(|i| w.y[i] as u32 * width + w.x[i] as u32));
        // (The edge term reads φ₁'s depth at its vertices' pixels: a point raster of its own,
        // below.)
        sc.flow.compute_at_into(model, cam, (p0, p1), &cfg.flow_config(), &sc.event_pixels);
    }
    let mf = &sc.flow;
    let mut cm = CmValue { loss: 0.0, focus_fw: 0.0, focus_bw: 0.0 };
    sc.baseline = None;
    if cfg.lambda_cm != 0.0 {
        let (a, b) = if cfg.flow == FlowRepr::Mesh {
            // At the events' pixels the CM term reads the mesh flow's slots, and hands ∂L/∂F
            // back per slot.
            let seed = cfg.dither.then_some(cfg.seed);
            match mf.at_set() {
                Some(set) => {
                    cm = cm_in(
                        &w,
                        (t0, t1),
                        set.into(),
                        Voting { focus: cfg.focus, dither_seed: seed, scale: cfg.iwe_scale },
                        None,
                        &mut sc.cm,
                    );
                    let (pixels, grad) = sc.cm.slot_gradient();
                    mf.adjoint_listed_with(model, pixels, grad, sc.phi0_gradient)
                }
                None => {
                    cm = cm_in(
                        &w,
                        (t0, t1),
                        mf.field().into(),
                        Voting { focus: cfg.focus, dither_seed: seed, scale: cfg.iwe_scale },
                        None,
                        &mut sc.cm,
                    );
                    mf.adjoint_sparse_with(model, sc.cm.grad(), sc.phi0_gradient)
                }
            }
        } else {
            let bf = BaselineFlow::compute(model, cam, p0, p1, cfg.flow, &cfg.samples);
            cm = cm_in(
                &w,
                (t0, t1),
                (&bf.field).into(),
                Voting { focus: cfg.focus, dither_seed: cfg.dither.then_some(cfg.seed), scale: cfg.iwe_scale },
                None,
                &mut sc.cm,
            );
            let g = bf.adjoint_sparse(&model.faces, sc.cm.grad());
            sc.baseline = Some(bf);
            g
        };
        add(&mut g0, &a, cfg.lambda_cm);
        add(&mut g1, &b, cfg.lambda_cm);
        sc.cm_grad1 = b.map(|x| cfg.lambda_cm * x);
    }
    sc.cm_evaluated = cfg.lambda_cm != 0.0;
    if !sc.cm_evaluated {
        sc.cm_grad1 = [0.0; NUM_PARAMS];
    }
    let (mut edge, mut edge_pairs) = (0.0, 0);
    if cfg.lambda_edge != 0.0 && sc.frozen {
        // Correspondences held from an earlier evaluation (ICP-style fitting): the edge term is
        // then a smooth least-squares function of φ₁ and needs no IWE.
        let (l, g) = if needs_flow && mf.sample(mf.n_samples() - 1).0 == 1.0 {
            let last = mf.sample(mf.n_samples() - 1);
            let t = edge_loss_from(model, cam, last.1, last.2, &sc.corr, cfg.edge.form);
            let (g0_edge, g1_edge) = mf.sample_vjp(mf.n_samples() - 1, &t.d_phi1);
            add(&mut g0, &g0_edge, cfg.lambda_edge);
            (t.loss, g1_edge)
        } else {
            let t = edge_loss_with_gradient(model, cam, p1, &sc.corr, cfg.edge.form);
            (t.loss, t.d_phi1)
        };
        add(&mut g1, &g, cfg.lambda_edge);
        edge = l;
        edge_pairs = sc.corr.len();
    } else if needs_flow && cfg.lambda_edge != 0.0 {
        sc.corr.clear();
        // The edge IWE is the forward IWE of the window's events (the CM term's, when it ran);
        // the reference code builds it from the latest 30 % of them, and on the pixel grid
        // when the CM term's is coarser.
        let iwe: &SparseIwe = if cfg.edge.form != EdgeForm::IweToVertexReference && cfg.lambda_cm != 0.0 && cfg.iwe_scale <= 1 {
            &sc.cm.iwe[0]
        } else {
            let we = if cfg.edge.form == EdgeForm::IweToVertexReference { w.slice_from(w.len() - w.len() * 3 / 10) } else { w };
            let span = (t1 - t0).max(1) as f64;
            sc.tt.clear();
            sc.tt.extend(we.t.iter().map(|&t| (t - t0) as f64 / span));
            sc.event_flow.clear();
            sc.event_flow.extend((0..we.len()).map(|i| mf.flow_at(we.x[i] as usize, we.y[i] as usize)));
            let offset = we.subpixel_offsets(&mut sc.edge_offset);
            sc.edge_iwe.vote(
                &Warp { events: we, tt: &sc.tt, flow: &sc.event_flow, offset },
                1.0,
                (cam.width as usize, cam.height as usize),
                None,
            );
            &sc.edge_iwe
        };
        // The mesh flow's first and last samples are the meshes at φ₀ and φ₁ (when the samples
        // include both ends): reuse their vertices (and, with a dense flow, φ₁'s raster).
        let (first, last) = (mf.sample(0), mf.sample(mf.n_samples() - 1));
        let (corr, (v, b)) = if first.0 == 0.0 && last.0 == 1.0 {
            let depth = if sc.dense_flow {
                DepthAt::Raster(last.3)
            } else {
                sc.vertex_depth.compute(cam, last.1, &model.faces);
                DepthAt::Points(&sc.vertex_depth)
            };
            let corr = correspondences_sparse(model, cam, &first.1.vertices, last.1, &depth, iwe, &cfg.edge);
            // ∂L/∂φ(1) → ∂L/∂φ₁ through the interpolation (the identity unless a rotation
            // vector was re-canonicalised).
            let t = edge_loss_from(model, cam, last.1, last.2, &corr, cfg.edge.form);
            let (g0_edge, g1_edge) = mf.sample_vjp(mf.n_samples() - 1, &t.d_phi1);
            add(&mut g0, &g0_edge, cfg.lambda_edge);
            (corr, (t.loss, g1_edge))
        } else {
            let corr = correspondences(model, cam, p0, p1, &iwe.iwe, &cfg.edge);
            let t = edge_loss_with_gradient(model, cam, p1, &corr, cfg.edge.form);
            (corr, (t.loss, t.d_phi1))
        };
        add(&mut g1, &b, cfg.lambda_edge);
        edge = v;
        edge_pairs = corr.len();
        sc.corr = corr;
    }
    let (mut contour, mut n_contour) = (0.0, 0);
    if cfg.lambda_contour != 0.0 {
        let map = win.edge_map(&cfg.contour);
        model.forward_into(p1, &mut sc.contour_out);
        if !sc.frozen {
            rasterize_into(cam, &sc.contour_out.vertices, &model.faces, SIDES, &mut sc.contour_raster);
            let normals = sc.contour_out.vertex_normals(&model.faces);
            sc.contour = contour_pairs(cam, &sc.contour_out, &normals, &sc.contour_raster, map, &cfg.contour);
        }
        let t = contour_loss_from(model, cam, (&sc.contour_out, p1), &sc.contour, map, &cfg.contour);
        add(&mut g1, &t.d_phi1, cfg.lambda_contour);
        (contour, n_contour) = (t.loss, sc.contour.len());
    }
    let mut keypoints = 0.0;
    if let Some(det) = win.detections().filter(|_| cfg.lambda_keypoints != 0.0) {
        model.forward_with_jacobian_into(p1, &mut sc.keypoint_out, &mut sc.keypoint_jac);
        let t = keypoint_loss_from(cam, (&sc.keypoint_out, &sc.keypoint_jac), det, &cfg.keypoints);
        add(&mut g1, &t.d_phi1, cfg.lambda_keypoints);
        keypoints = t.loss;
    }
    let mut pose = 0.0;
    if cfg.lambda_pose != 0.0 {
        let t = smooth_with_gradient(&HandParams::zeros(), p1, SmoothForm::Quadratic, &POSE_PRIOR_SCALE);
        add(&mut g1, &t.d_phi1, cfg.lambda_pose);
        pose = t.loss;
    }
    let mut smooth = 0.0;
    if cfg.lambda_smooth != 0.0 {
        let t = smooth_with_gradient(sc.prior_centre.as_ref().unwrap_or(p0), p1, cfg.smooth, &cfg.smooth_scale);
        if sc.prior_centre.is_none() {
            add(&mut g0, &t.d_phi0, cfg.lambda_smooth);
        }
        add(&mut g1, &t.d_phi1, cfg.lambda_smooth);
        smooth = t.loss;
    }
    if !sc.phi0_gradient {
        g0 = [0.0; NUM_PARAMS];
    }
    let total = cfg.lambda_cm * cm.loss
        + cfg.lambda_edge * edge
        + cfg.lambda_smooth * smooth
        + cfg.lambda_contour * contour
        + cfg.lambda_keypoints * keypoints
        + cfg.lambda_pose * pose;
    let terms = Terms {
        cm: cm.loss,
        focus_fw: cm.focus_fw,
        focus_bw: cm.focus_bw,
        edge,
        edge_pairs,
        smooth,
        contour,
        contour_pairs: n_contour,
        keypoints,
        pose,
        total,
    };
    (terms, g0, g1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::iwe::{normalised_times, warp_and_vote};
    use crate::objective::cm::event_flow;
    use crate::objective::Term;

    /// The edge term computed from the mesh flow's shared first/last samples equals the
    /// standalone computation (own forward passes and raster).
    #[test]
    fn the_shared_edge_path_equals_the_standalone_one() {
        use crate::sim::{simulate, Gesture, Motion, SimConfig};
        let model = hand_model::builtin::load().unwrap();
        let motion = Motion::new(&model, Gesture::Pinch, 1.0, 0.4, 0.2, 2);
        let sc = SimConfig::default();
        let sim = simulate(&model, &motion, &sc, 0.2, 2);
        let (t0, t1) = (66_667, 133_333);
        let w = sim.events.window(t0, t1);
        let (p0, mut p1) = (motion.params_at(0.066667), motion.params_at(0.133333));
        p1.trans[1] += 0.003;
        let cfg = ObjectiveConfig { lambda_cm: 0.0, lambda_smooth: 0.0, lambda_edge: 1.0, ..ObjectiveConfig::paper() };
        let (terms, g0, g1) = objective_with_gradient(&FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg), &p1, &cfg);
        let mf = MeshFlow::compute(&model, &sc.camera, &p0, &p1, &cfg.flow_config());
        let iwe = warp_and_vote(&w, &normalised_times(&w, t0, t1), &event_flow(&w, mf.field()), 1.0, 346, 260);
        let corr = correspondences(&model, &sc.camera, &p0, &p1, &iwe, &cfg.edge);
        let Term { loss: l, d_phi1: g, .. } = edge_loss_with_gradient(&model, &sc.camera, &p1, &corr, cfg.edge.form);
        assert_eq!(terms.edge_pairs, corr.len());
        assert!((terms.edge - l).abs() < 1e-9 * l.max(1.0), "{} vs {l}", terms.edge);
        assert!(g.iter().zip(&g1).all(|(a, b)| (a - b).abs() < 1e-7 * (1.0 + a.abs())));
        assert!(g0.iter().all(|x| x.abs() < 1e-9), "the edge term does not depend on φ₀");
    }

    /// A scratch reused across different windows, poses and presets gives what fresh buffers give
    /// (the previous mesh flow box and IWE supports are cleared).
    #[test]
    fn a_reused_scratch_equals_fresh_buffers() {
        use crate::sim::{simulate, Gesture, Motion, SimConfig};
        let model = hand_model::builtin::load().unwrap();
        let sc = SimConfig::default();
        let mut scratch = ObjectiveScratch::default();
        for (k, (gesture, dist)) in [(Gesture::Wave, 0.35), (Gesture::Grab, 0.5), (Gesture::Pinch, 0.3)].into_iter().enumerate() {
            let motion = Motion::new(&model, gesture, 1.0, dist, 0.2, k as u64);
            let sim = simulate(&model, &motion, &sc, 0.2, k as u64);
            let (t0, t1) = (66_667, 133_333);
            let w = sim.events.window(t0, t1);
            let (p0, p1) = (motion.params_at(0.066667), motion.params_at(0.133333));
            for cfg in [ObjectiveConfig::paper(), ObjectiveConfig::reference_code()] {
                let fresh = objective_with_gradient(&FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg), &p1, &cfg);
                let reused =
                    objective_with_gradient_in(&mut scratch, &FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg), &p1, &cfg);
                assert_eq!(fresh.0.edge_pairs, reused.0.edge_pairs);
                assert!((fresh.0.total - reused.0.total).abs() < 1e-12 * fresh.0.total.abs().max(1.0), "{gesture:?}");
                assert!(fresh
                    .1
                    .iter()
                    .chain(&fresh.2)
                    .zip(reused.1.iter().chain(&reused.2))
                    .all(|(a, b)| (a - b).abs() < 1e-9 * (1.0 + a.abs())));
            }
        }
    }

    /// The mesh flow computed only at the events' pixels gives the objective and gradients of
    /// the flow over the whole box, bit for bit (the same sums in the same order), for every
    /// preset and across reused scratches; the flow itself agrees at every event's pixel and
    /// is zero elsewhere. A scratch holding φ₀ gives the same value and ∂L/∂φ₁.
    #[test]
    fn the_flow_at_the_events_pixels_gives_the_dense_flows_objective() {
        use crate::sim::{simulate, Gesture, Motion, SimConfig};
        let model = hand_model::builtin::load().unwrap();
        let sc = SimConfig::default();
        let (mut sparse, mut dense, mut held) =
            (ObjectiveScratch::default(), ObjectiveScratch::with_dense_flow(), ObjectiveScratch::holding_phi0());
        for (k, (gesture, dist)) in [(Gesture::Wave, 0.35), (Gesture::Pinch, 0.3)].into_iter().enumerate() {
            let motion = Motion::new(&model, gesture, 1.0, dist, 0.2, k as u64);
            let sim = simulate(&model, &motion, &sc, 0.2, k as u64);
            let (t0, t1) = (66_667, 133_333);
            let w = sim.events.window(t0, t1);
            let (p0, p1) = (motion.params_at(0.066667), motion.params_at(0.133333));
            for cfg in [ObjectiveConfig::paper(), ObjectiveConfig::reference_code(), ObjectiveConfig::fit()] {
                let a = objective_with_gradient_in(&mut sparse, &FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg), &p1, &cfg);
                let b = objective_with_gradient_in(&mut dense, &FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg), &p1, &cfg);
                assert_eq!(a, b, "{gesture:?}");
                // Holding φ₀: the same value and ∂L/∂φ₁, no ∂L/∂φ₀.
                let c = objective_with_gradient_in(&mut held, &FitWindow::new(&model, &sc.camera, w, (t0, t1), &p0, &cfg), &p1, &cfg);
                assert_eq!((&c.0, c.1, c.2), (&a.0, [0.0; NUM_PARAMS], a.2), "{gesture:?}");
                let (fs, fd) = (&sparse.images().unwrap().2, &dense.images().unwrap().2);
                // The events the objective sees (capped with its seed).
                let seen = crate::events::filters::subsample_window(&w, cfg.event_cap, cfg.seed);
                let mut at_event = vec![false; fs.flow.len()];
                (0..seen.len()).for_each(|i| at_event[seen.y[i] as usize * fs.width + seen.x[i] as usize] = true);
                assert!(fd.covered.iter().filter(|&&c| c).count() > fs.covered.iter().filter(|&&c| c).count());
                for k in 0..fs.flow.len() {
                    if at_event[k] {
                        assert_eq!((fs.flow[k], fs.covered[k]), (fd.flow[k], fd.covered[k]), "pixel {k}");
                    } else {
                        assert_eq!((fs.flow[k], fs.covered[k]), ([0.0; 2], false), "pixel {k}");
                    }
                }
            }
        }
    }

    #[test]
    fn presets_have_the_papers_and_the_codes_weights_and_round_trip_through_json() {
        let p = ObjectiveConfig::preset("paper").unwrap();
        assert_eq!((p.lambda_cm, p.lambda_edge, p.lambda_smooth, p.samples.len()), (3.0, 0.2, 0.1, 5));
        let r = ObjectiveConfig::preset("reference-code").unwrap();
        assert_eq!((r.lambda_cm, r.lambda_edge, r.lambda_smooth, r.samples.len()), (3.0, 0.05, 0.2, 4));
        let json = serde_json::to_string(&r).unwrap();
        assert_eq!(serde_json::from_str::<ObjectiveConfig>(&json).unwrap(), r);
        // Partial configs fill in the defaults (the `fit` preset).
        let partial: ObjectiveConfig = serde_json::from_str(r#"{"lambda_edge": 0.5}"#).unwrap();
        assert_eq!((partial.lambda_edge, partial.lambda_cm, partial.lambda_smooth), (0.5, 3.0, 10.0));
        assert_eq!(partial.smooth, SmoothForm::Quadratic);
        let e = ObjectiveConfig::preset("events").unwrap();
        assert_eq!((e.lambda_cm, e.lambda_edge, e.lambda_smooth, e.smooth_scale, e.dither), (3.0, 0.0, 0.1, [1.0, 1.0, 10.0, 10.0], true));
        assert!(ObjectiveConfig::preset("nope").is_none());
    }
}
