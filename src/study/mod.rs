//! The paper's fitting studies (issue 7, in progress): [`noise`], the σ-noise ablation.

pub mod noise;
