//! `evhandfit flownet train | eval`: the FlowNet's training on simulated windows (seeded,
//! checkpointed, resumable) and its endpoint error on a held-out simulated set.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use evhandfit::flownet::data::{generate, held_out_config, training_gestures, DataConfig, EVAL_SEED};
use evhandfit::flownet::infer::{FlowNet, NetInfo, SHIPPED_WEIGHTS};
use evhandfit::flownet::train::{parameter_count, save, TrainConfig, Trainer};
use indicatif::{ProgressBar, ProgressStyle};

use super::common::write_atomic;

#[derive(Debug, Subcommand)]
pub enum FlownetCommand {
    /// Trains on simulated windows; writes DIR/flownet.safetensors and DIR/flownet.json.
    Train(TrainArgs),
    /// Endpoint error of a network on the held-out simulated set.
    Eval(EvalArgs),
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Output folder (checkpoints, the final weights, the report).
    #[arg(long)]
    pub out: PathBuf,
    /// Training windows.
    #[arg(long, default_value_t = 1500)]
    pub train_samples: u64,
    /// Optimiser steps.
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    /// Samples per batch.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// U-Net base width.
    #[arg(long, default_value_t = 16)]
    pub width: usize,
    /// Crop side (px, divisible by 4).
    #[arg(long, default_value_t = 64)]
    pub size: usize,
    /// AdamW learning rate.
    #[arg(long, default_value_t = 2e-3)]
    pub lr: f64,
    /// Seed of the weights and the batch order.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seed of the training set.
    #[arg(long, default_value_t = 1)]
    pub data_seed: u64,
    /// Held-out windows evaluated at the end.
    #[arg(long, default_value_t = 200)]
    pub eval_samples: u64,
    /// Save a checkpoint every this many steps.
    #[arg(long, default_value_t = 100)]
    pub checkpoint_every: usize,
    /// Start afresh even if the folder has a checkpoint.
    #[arg(long)]
    pub restart: bool,
    /// Overwrite existing final weights.
    #[arg(long)]
    pub force: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Weights (safetensors, with its .json beside it); default: the shipped ones.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Held-out windows.
    #[arg(long, default_value_t = 200)]
    pub samples: u64,
    /// Seed of the held-out set.
    #[arg(long, default_value_t = EVAL_SEED)]
    pub seed: u64,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(c: FlownetCommand) -> Result<()> {
    match c {
        FlownetCommand::Train(a) => train(&a),
        FlownetCommand::Eval(a) => eval(&a),
    }
}

pub(super) fn bar(len: u64, what: &str) -> ProgressBar {
    let b = ProgressBar::new(len);
    b.set_style(
        ProgressStyle::with_template(&format!("{{prefix:>10}} {{bar:30}} {{pos}}/{{len}} {what} {{msg}} [{{elapsed}}<{{eta}}]"))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b
}

/// A set drawn in chunks of 50 by `draw` (for the progress bar), the same as one call.
pub(super) fn generate_with_bar<S>(n: u64, label: &str, draw: impl Fn(std::ops::Range<u64>) -> Vec<S>) -> Vec<S> {
    let b = bar(n, "windows");
    b.set_prefix(label.to_string());
    let (mut out, mut i) = (vec![], 0);
    while i < n {
        let j = (i + 50).min(n);
        out.extend(draw(i..j));
        b.set_position(j);
        i = j;
    }
    b.finish_and_clear();
    out
}

/// The checks every training run makes of its flags; returns the final weights' path
/// `out/<name>` (refused where it exists without `--force`), the folder made.
pub(super) fn prepare_run(a: &TrainArgs, name: &str) -> Result<PathBuf> {
    if a.train_samples == 0 || a.steps == 0 || a.batch == 0 || a.eval_samples == 0 || a.width == 0 {
        bail!("--train-samples, --steps, --batch, --width and --eval-samples must be at least 1");
    }
    if !a.size.is_multiple_of(4) || a.size < 8 {
        bail!("--size {} must be a multiple of 4 and at least 8", a.size);
    }
    let final_path = a.out.join(name);
    if final_path.exists() && !a.force {
        bail!("{} exists (pass --force to overwrite)", final_path.display());
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    Ok(final_path)
}

/// Runs `step` (one optimiser step: the steps done and the batch's loss) until `a.steps`, from
/// `done` steps, with a progress bar, `save` every `a.checkpoint_every` steps and at the end;
/// appends the losses; returns the seconds it took.
pub(super) fn run_steps<T>(
    t: &mut T,
    a: &TrainArgs,
    (done, losses): (usize, &mut Vec<f64>),
    step: impl Fn(&mut T) -> Result<(usize, f64)>,
    save: impl Fn(&T, &[f64]) -> Result<()>,
) -> Result<f64> {
    let b = bar(a.steps as u64, "steps");
    b.set_prefix("train");
    b.set_position(done as u64);
    let clock = Instant::now();
    let mut at = done;
    while at < a.steps {
        let (k, l) = step(t)?;
        at = k;
        losses.push(l);
        let recent = &losses[losses.len().saturating_sub(50)..];
        b.set_message(format!("loss {:.4}", recent.iter().sum::<f64>() / recent.len() as f64));
        b.set_position(at as u64);
        if at % a.checkpoint_every.max(1) == 0 || at == a.steps {
            save(t, losses)?;
        }
    }
    b.finish_and_clear();
    Ok(clock.elapsed().as_secs_f64())
}

#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Checkpoint {
    step: usize,
    train: TrainConfig,
    data: DataConfig,
    train_samples: u64,
    data_seed: u64,
    losses: Vec<f64>,
}

fn train(a: &TrainArgs) -> Result<()> {
    let final_path = prepare_run(a, "flownet.safetensors")?;
    let model = hand_model::builtin::load()?;
    let data = DataConfig { size: a.size, gestures: training_gestures(), ..DataConfig::default() };
    let tcfg =
        TrainConfig { width: a.width, size: a.size, batch: a.batch, steps: a.steps, lr: a.lr, seed: a.seed, ..TrainConfig::default() };
    let (ck_w, ck_j) = (a.out.join("checkpoint.safetensors"), a.out.join("checkpoint.json"));
    let mut losses = vec![];
    let mut trainer = if ck_j.exists() && !a.restart {
        let ck: Checkpoint = serde_json::from_slice(&std::fs::read(&ck_j)?).with_context(|| format!("reading {}", ck_j.display()))?;
        // `--steps` may differ: a resumed run can also train longer.
        let same = TrainConfig { steps: ck.train.steps, ..tcfg.clone() } == ck.train;
        if !same || ck.data != data || ck.train_samples != a.train_samples || ck.data_seed != a.data_seed {
            bail!("{} was made with other settings; pass the same flags, or --restart", ck_j.display());
        }
        let bytes = std::fs::read(&ck_w).with_context(|| format!("reading {}", ck_w.display()))?;
        losses = ck.losses;
        eprintln!("resuming at step {}", ck.step);
        Trainer::resume(tcfg.clone(), &bytes, ck.step)?
    } else {
        Trainer::new(tcfg.clone())
    };
    let t_data = Instant::now();
    let set = generate_with_bar(a.train_samples, "train set", |r| generate(&model, &data, a.data_seed, r));
    let data_s = t_data.elapsed().as_secs_f64();
    if set.is_empty() {
        bail!("the simulator produced no usable training window");
    }
    eprintln!("{} training windows in {data_s:.1} s; {} parameters", set.len(), parameter_count(&trainer.model));
    let save_ck = |tr: &Trainer, losses: &[f64]| -> Result<()> {
        write_atomic(&ck_w, &tr.weights()?, true)?;
        let ck = Checkpoint {
            step: tr.step,
            train: tcfg.clone(),
            data: data.clone(),
            train_samples: a.train_samples,
            data_seed: a.data_seed,
            losses: losses.to_vec(),
        };
        write_atomic(&ck_j, &serde_json::to_vec_pretty(&ck)?, true)
    };
    let start_step = trainer.step;
    let train_s = run_steps(
        &mut trainer,
        a,
        (start_step, &mut losses),
        |t| {
            let l = t.step(&set)?;
            Ok((t.step, l))
        },
        save_ck,
    )?;
    let steps_run = trainer.step - start_step;
    let info = NetInfo { width: a.width, size: a.size, margin: data.margin };
    write_atomic(&final_path, &save(&trainer.model)?, a.force)?;
    write_atomic(&final_path.with_extension("json"), &serde_json::to_vec_pretty(&info)?, true)?;
    // Held-out EPE with the saved weights, as a user would load them.
    let net = FlowNet::load(&final_path)?;
    let held = generate_with_bar(a.eval_samples, "held out", |r| generate(&model, &held_out_config(a.size), EVAL_SEED, r));
    let (epe, zero) = net.evaluate(&held)?;
    let (train_epe, train_zero) = net.evaluate(&set[..set.len().min(200)])?;
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len().max(1) as f64;
    let report = serde_json::json!({
        "weights": final_path, "parameters": parameter_count(&trainer.model),
        "train_windows": set.len(), "steps": trainer.step, "steps_this_run": steps_run, "batch": a.batch,
        "seconds_data": data_s, "seconds_train": train_s,
        "loss_first_50": mean(&losses[..losses.len().min(50)]), "loss_last_50": mean(&losses[losses.len().saturating_sub(50)..]),
        "train_epe_px": train_epe, "train_zero_epe_px": train_zero,
        "held_out_windows": held.len(), "held_out_epe_px": epe, "held_out_zero_epe_px": zero,
    });
    write_atomic(&a.out.join("report.json"), &serde_json::to_vec_pretty(&report)?, true)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{} steps ({} this run) in {train_s:.0} s; loss {:.4} → {:.4}",
            trainer.step,
            steps_run,
            report["loss_first_50"].as_f64().unwrap_or(0.0),
            report["loss_last_50"].as_f64().unwrap_or(0.0)
        );
        println!("EPE (crop px per window, hand pixels): train {train_epe:.3} (zero flow {train_zero:.3}), held out {epe:.3} (zero flow {zero:.3}, {} windows)", held.len());
        println!("weights: {}", final_path.display());
    }
    Ok(())
}

fn eval(a: &EvalArgs) -> Result<()> {
    if a.samples == 0 {
        bail!("--samples must be at least 1");
    }
    let path = a.weights.clone().unwrap_or_else(|| PathBuf::from(SHIPPED_WEIGHTS));
    let net = load_net(&path)?;
    let model = hand_model::builtin::load()?;
    let t = Instant::now();
    let held = generate_with_bar(a.samples, "held out", |r| generate(&model, &held_out_config(net.info.size), a.seed, r));
    let (epe, zero) = net.evaluate(&held)?;
    let doc = serde_json::json!({"weights": path, "windows": held.len(), "seed": a.seed, "epe_px": epe, "zero_epe_px": zero, "seconds": t.elapsed().as_secs_f64()});
    if a.json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        println!("held-out EPE {epe:.3} crop px per window (zero flow {zero:.3}) over {} windows (seed {})", held.len(), a.seed);
    }
    Ok(())
}

/// Loads weights with a one-line error naming the file.
pub fn load_net(path: &Path) -> Result<FlowNet> {
    FlowNet::load(path).with_context(|| format!("loading the FlowNet from {}", path.display()))
}
