//! Optical flow of the hand over a window: [`mesh`] is the paper's mesh flow (REFERENCE.md §4)
//! with its adjoint; [`baselines`] has linear flow and vertex flow for the comparison.

pub mod baselines;
pub mod mesh;

/// Which flow the CM term warps the events by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FlowRepr {
    /// Mesh flow (the paper's).
    #[default]
    Mesh,
    /// Linear flow (EventHPE).
    Linear,
    /// Vertex flow (Hasson et al.).
    Vertex,
}

impl FlowRepr {
    /// All three, mesh first.
    pub const ALL: [FlowRepr; 3] = [FlowRepr::Mesh, FlowRepr::Linear, FlowRepr::Vertex];

    /// Its name (`mesh`, `linear`, `vertex`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Mesh => "mesh",
            Self::Linear => "linear",
            Self::Vertex => "vertex",
        }
    }
}

/// A dense flow field over the image, px per window, with the pixels it covers.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowField {
    /// Width (px).
    pub width: usize,
    /// Height (px).
    pub height: usize,
    /// Flow per pixel, row-major ((0, 0) off the hand).
    pub flow: Vec<[f64; 2]>,
    /// Whether a pixel is covered.
    pub covered: Vec<bool>,
}

impl FlowField {
    /// An empty field.
    pub fn zeros(width: usize, height: usize) -> Self {
        Self { width, height, flow: vec![[0.0; 2]; width * height], covered: vec![false; width * height] }
    }

    /// Flow at pixel (x, y) (zero outside the image).
    pub fn at(&self, x: usize, y: usize) -> [f64; 2] {
        if x < self.width && y < self.height {
            self.flow[y * self.width + x]
        } else {
            [0.0; 2]
        }
    }
}
