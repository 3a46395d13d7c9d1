//! `evhandfit study noise`: the paper's σ-noise fitting experiment on simulated random-motion
//! triples (REFERENCE.md §9), writing the table as Markdown, CSV and JSON.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use evhandfit::study::noise::{self, NoiseConfig};
use indicatif::{ProgressBar, ProgressStyle};

use super::common::write_atomic;

#[derive(Debug, Subcommand)]
pub enum StudyCommand {
    /// The σ-noise ablation: perturbed outer frames of triples, fitted by each row's objective.
    Noise(NoiseArgs),
}

#[derive(Debug, Args)]
pub struct NoiseArgs {
    /// Output folder: noise.md, noise.csv, noise.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Noise levels, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [0.16, 0.20, 0.24, 0.28, 0.32])]
    pub sigmas: Vec<f64>,
    /// Triples per σ.
    #[arg(long, default_value_t = 65)]
    pub samples: usize,
    /// Seed of the sequences and the noise.
    #[arg(long, default_value_t = 8840)]
    pub seed: u64,
    /// Overwrite existing outputs.
    #[arg(long)]
    pub force: bool,
    /// Print the table as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(c: StudyCommand) -> Result<()> {
    match c {
        StudyCommand::Noise(a) => run_noise(&a),
    }
}

fn run_noise(a: &NoiseArgs) -> Result<()> {
    if a.samples == 0 || a.sigmas.is_empty() {
        bail!("need at least one sample and one σ");
    }
    if let Some(s) = a.sigmas.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
        bail!("σ must be finite and ≥ 0 (got {s})");
    }
    let md_path = a.out.join("noise.md");
    if md_path.exists() && !a.force {
        bail!("{} exists (pass --force to overwrite)", md_path.display());
    }
    let model = hand_model::builtin::load()?;
    let cfg = NoiseConfig { sigmas: a.sigmas.clone(), samples: a.samples, seed: a.seed, ..NoiseConfig::default() };
    let bar = if a.json { ProgressBar::hidden() } else { ProgressBar::new((cfg.sigmas.len() * cfg.rows.len() * cfg.samples) as u64) };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} fits [{elapsed}<{eta}]").unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let t = Instant::now();
    let cells = noise::run(&model, &cfg, &|| bar.inc(1)).map_err(|e| anyhow::anyhow!("{e}"))?;
    bar.finish_and_clear();
    let wall = t.elapsed().as_secs_f64();
    let md = format!(
        "{}\n{} simulated random-motion triples per σ, seed {}, {:.2} ms windows; wall time {wall:.0} s on {} threads.\n",
        noise::markdown(&cells, &cfg.rows),
        cfg.samples,
        cfg.seed,
        cfg.window_us as f64 * 1e-3,
        rayon::current_num_threads()
    );
    let mut csv = String::from("row,sigma,samples,initial_mpjpe_mm,delta_mpjpe_mm,pa_mpjpe_after_mm,seconds_per_sample\n");
    for c in &cells {
        csv += &format!("\"{}\",{},{},{},{},{},{}\n", c.row, c.sigma, c.samples, c.initial_mm, c.delta_mm, c.pa_after_mm, c.seconds);
    }
    let doc = serde_json::json!({"config": cfg, "cells": cells, "wall_seconds": wall});
    write_atomic(&a.out.join("noise.json"), &serde_json::to_vec_pretty(&doc)?, a.force)?;
    write_atomic(&a.out.join("noise.csv"), csv.as_bytes(), a.force)?;
    write_atomic(&md_path, md.as_bytes(), a.force)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        print!("{md}");
    }
    Ok(())
}
