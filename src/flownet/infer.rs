//! Inference: the shipped (or any saved) FlowNet on one window.

use burn::tensor::{Device, Tensor, TensorData};

use super::data::{input_of, Crop, BINS};
use super::net::{UNet, FLOW_SCALE};
use super::train::{load_into, FlowNetError};
use crate::camera::Camera;
use crate::events::Window;
use crate::flow::FlowField;

/// Where the shipped weights and their settings live (in the source tree).
pub const SHIPPED_WEIGHTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/data/flownet.safetensors");
/// The shipped network's settings (JSON of [`NetInfo`]).
pub const SHIPPED_INFO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/data/flownet.json");

/// What a weights file needs besides its tensors: the network's shape.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NetInfo {
    /// Base width c.
    pub width: usize,
    /// Crop side N.
    pub size: usize,
    /// Crop margin around the hand's box (as trained).
    pub margin: f64,
}

/// A weights file's bytes and the [`NetInfo`] of its `.json` beside it (same stem).
pub fn read_weights(weights: &std::path::Path) -> Result<(Vec<u8>, NetInfo), FlowNetError> {
    let bytes = std::fs::read(weights).map_err(|e| FlowNetError::Weights(format!("{}: {e}", weights.display())))?;
    let info_path = weights.with_extension("json");
    let text = std::fs::read_to_string(&info_path).map_err(|e| FlowNetError::Weights(format!("{}: {e}", info_path.display())))?;
    let info = serde_json::from_str(&text).map_err(|e| FlowNetError::Weights(format!("{}: {e}", info_path.display())))?;
    Ok((bytes, info))
}

/// A loaded FlowNet.
pub struct FlowNet {
    model: UNet,
    /// Its shape.
    pub info: NetInfo,
    device: Device,
}

impl FlowNet {
    /// From safetensors bytes and the network's shape.
    pub fn from_bytes(bytes: &[u8], info: NetInfo) -> Result<Self, FlowNetError> {
        let device = Device::flex();
        let mut model = UNet::new(BINS, info.width, &device);
        load_into(&mut model, bytes)?;
        Ok(Self { model, info, device })
    }

    /// From a weights file and its `.json` settings beside it (same stem).
    pub fn load(weights: &std::path::Path) -> Result<Self, FlowNetError> {
        let (bytes, info) = read_weights(weights)?;
        Self::from_bytes(&bytes, info)
    }

    /// The weights shipped in `data/`.
    pub fn shipped() -> Result<Self, FlowNetError> {
        Self::load(std::path::Path::new(SHIPPED_WEIGHTS))
    }

    /// Endpoint errors on a set (see [`super::train::evaluate`]).
    pub fn evaluate(&self, set: &[super::data::Sample]) -> Result<(f64, f64), FlowNetError> {
        super::train::evaluate(&self.model, set, self.info.size, &self.device)
    }

    /// Predicted flow in the crop, crop px per window, `[2][N][N]`, from the voxel grid input.
    pub fn predict_input(&self, input: &[f32]) -> Result<Vec<f32>, FlowNetError> {
        let n = self.info.size;
        if input.len() != BINS * n * n {
            return Err(FlowNetError::Shape(format!("{} input values for a {n}×{n} network", input.len())));
        }
        let x = Tensor::<4>::from_data(TensorData::new(input.to_vec(), [1, BINS, n, n]), &self.device);
        let out = self.model.forward(x).into_data().try_to_vec::<f32>().map_err(|e| FlowNetError::Shape(format!("{e:?}")))?;
        Ok(out.into_iter().map(|v| v * FLOW_SCALE).collect())
    }

    /// The predicted flow of window [t0, t1] in `crop`, as a sensor-sized field (sensor px per
    /// window, bilinear in the crop grid) covering the sensor pixels inside the crop.
    pub fn predict(&self, w: &Window<'_>, t0: i64, t1: i64, crop: &Crop, cam: &Camera) -> Result<FlowField, FlowNetError> {
        if crop.size != self.info.size {
            return Err(FlowNetError::Shape(format!("a {} px crop for a {} px network", crop.size, self.info.size)));
        }
        let pred = self.predict_input(&input_of(w, t0, t1, crop))?;
        Ok(crop_to_sensor(&pred, crop, cam))
    }
}

/// A crop-grid flow `[2][N][N]` (crop px per window) as a sensor field (sensor px per window),
/// bilinear between crop pixel centres, covering the sensor pixels whose centre falls inside
/// the crop's outermost pixel centres.
pub fn crop_to_sensor(pred: &[f32], crop: &Crop, cam: &Camera) -> FlowField {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let n = crop.size;
    let mut f = FlowField::zeros(w, h);
    let s = crop.scale();
    let (x0, y0) = (crop.area.x0 as usize, crop.area.y0 as usize);
    let (x1, y1) = ((x0 + crop.area.width as usize).min(w), (y0 + crop.area.height as usize).min(h));
    for y in y0..y1 {
        for x in x0..x1 {
            let [u, v] = crop.to_crop(x as f64, y as f64);
            if !(u >= 0.0 && v >= 0.0 && u <= (n - 1) as f64 && v <= (n - 1) as f64) {
                continue;
            }
            let (ui, vi) = ((u.floor() as usize).min(n.saturating_sub(2)), (v.floor() as usize).min(n.saturating_sub(2)));
            let (fu, fv) = (u - ui as f64, v - vi as f64);
            let at = |c: usize, uu: usize, vv: usize| pred[c * n * n + vv * n + uu] as f64;
            let bil = |c: usize| {
                (1.0 - fu) * (1.0 - fv) * at(c, ui, vi)
                    + fu * (1.0 - fv) * at(c, ui + 1, vi)
                    + (1.0 - fu) * fv * at(c, ui, vi + 1)
                    + fu * fv * at(c, ui + 1, vi + 1)
            };
            f.flow[y * w + x] = [bil(0) * s, bil(1) * s];
            f.covered[y * w + x] = true;
        }
    }
    f
}

impl FlowNet {
    /// The learned initialiser for the window `win` whose start is its φ₀: the crop around φ₀'s
    /// projected hand, the predicted flow, and φ₁ from it by [`super::init::pose_from_flow`].
    pub fn initialise(
        &self,
        win: &crate::window::FitWindow<'_>,
        flow_cfg: &crate::flow::mesh::MeshFlowConfig,
        init_cfg: &super::init::FlowInitConfig,
    ) -> Result<super::init::FlowInit, FlowNetError> {
        let (model, cam, p0, (t0, t1), w) = (win.model, &win.camera, &win.p0, (win.t0, win.t1), &win.events());
        let crop = Crop::around_hand(model, cam, p0, self.info.size, self.info.margin)
            .ok_or_else(|| FlowNetError::Shape("the hand at φ₀ projects outside the image".into()))?;
        let field = self.predict(w, t0, t1, &crop, cam)?;
        Ok(super::init::pose_from_flow(model, cam, p0, &field, flow_cfg, init_cfg))
    }

    /// This network as `track`'s and `refine`'s learned initialiser ([`InitKind::FlowNet`]):
    /// (window, t0, t1, φ₀) → φ₁ by [`FlowNet::initialise`] on all the window's events, with the
    /// mesh-flow samples of `cfg`'s objective and its flow → pose settings.
    ///
    /// [`InitKind::FlowNet`]: crate::track::InitKind::FlowNet
    pub fn into_initialiser<'a>(
        self,
        model: &'a hand_model::HandModel,
        cam: &'a Camera,
        cfg: &crate::track::TrackConfig,
    ) -> Box<crate::track::LearnedInit<'a>> {
        let (flow_cfg, init_cfg) = (cfg.fit.objective.flow_config(), cfg.flownet.clone());
        Box::new(move |w, t0, t1, p0| {
            let win = crate::window::FitWindow::uncapped(model, cam, *w, (t0, t1), p0);
            self.initialise(&win, &flow_cfg, &init_cfg).map(|r| r.params).map_err(|e| e.to_string())
        })
    }
}
