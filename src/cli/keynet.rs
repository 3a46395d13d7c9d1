//! `evhandfit keynet train | eval`: the keypoint network's training on randomised simulated
//! windows (seeded, checkpointed, resumable) and its keypoint error on a held-out set.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use evhandfit::flownet::data::{training_gestures, EVAL_SEED};
use evhandfit::flownet::infer::NetInfo;
use evhandfit::flownet::keynet::{KeyLossWeights, KeyScores, KeyTrainer, KeypointNet, SHIPPED_KEYNET};
use evhandfit::flownet::keypoints::{
    generate_keys, held_out_ranges, held_out_turned_ranges, held_out_wide_ranges, SceneRanges, HELD_OUT_TURN_RAD,
};
use evhandfit::flownet::train::{parameter_count, save, TrainConfig};

use super::common::write_atomic;
pub use super::flownet::EvalArgs;
use super::flownet::{generate_with_bar, prepare_run, run_steps, TrainArgs as RunArgs};

#[derive(Debug, Subcommand)]
pub enum KeynetCommand {
    /// Trains on randomised simulated windows; writes DIR/keynet.safetensors and DIR/keynet.json.
    Train(KeyTrainArgs),
    /// Keypoint error of a network on the held-out simulated set.
    Eval(EvalArgs),
}

#[derive(Debug, Args)]
pub struct KeyTrainArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Weight of the keypoints' and depths' negative log-likelihoods (the spreads' calibration).
    #[arg(long, default_value_t = KeyLossWeights::default().nll_weight)]
    pub nll_weight: f64,
    /// Weight of the root-relative depths' L1 error (in cm).
    #[arg(long, default_value_t = KeyLossWeights::default().depth_weight)]
    pub depth_weight: f64,
    /// Weight of the mask's cross-entropy.
    #[arg(long, default_value_t = KeyLossWeights::default().mask_weight)]
    pub mask_weight: f64,
    /// Share of training windows whose crop is widened up to 3× (the network learns the hand's
    /// size in the crop, so that a start or a track with the wrong size can correct it).
    #[arg(long, default_value_t = SceneRanges::default().wide)]
    pub wide: f64,
    /// Start from these weights (same width and crop side) instead of random ones: fine-tuning.
    #[arg(long)]
    pub init_weights: Option<PathBuf>,
    /// Share of training windows with random motion (keyframes over each joint's whole range);
    /// the others draw one of the training gestures (random motion among them).
    #[arg(long, default_value_t = SceneRanges::default().random_share)]
    pub random_share: f64,
    /// Draw each training window anywhere in its gesture's first two cycles, not only near its
    /// start.
    #[arg(long)]
    pub whole_cycle: bool,
    /// Turn the hand about its wrist by a rotation vector with components uniform in ±this (rad).
    #[arg(long, default_value_t = SceneRanges::default().turn_rad)]
    pub turn: f64,
}

pub fn run(c: KeynetCommand) -> Result<()> {
    match c {
        KeynetCommand::Train(a) => train(&a),
        KeynetCommand::Eval(a) => eval(&a),
    }
}

#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Checkpoint {
    step: usize,
    train: TrainConfig,
    loss: KeyLossWeights,
    data: SceneRanges,
    train_samples: u64,
    data_seed: u64,
    #[serde(default)]
    init_weights: Option<PathBuf>,
    losses: Vec<f64>,
}

fn print_scores(label: &str, s: &KeyScores) {
    println!(
        "{label}: keypoint error {:.2} crop px (all at the centre {:.2}); within 1σ {:.0} %, 2σ {:.0} % (calibrated 39 / 86 %); mask IoU {:.3}",
        s.error_px,
        s.centre_px,
        100.0 * s.within_1s,
        100.0 * s.within_2s,
        s.mask_iou
    );
    println!(
        "{label}: root-relative depth error {:.1} mm (all at the wrist's depth {:.1}); within 1σ {:.0} %, 2σ {:.0} % (calibrated 68 / 95 %)",
        s.depth_mm,
        s.zero_depth_mm,
        100.0 * s.depth_within_1s,
        100.0 * s.depth_within_2s
    );
}

fn train(args: &KeyTrainArgs) -> Result<()> {
    let a = &args.run;
    let final_path = prepare_run(a, "keynet.safetensors")?;
    let model = hand_model::builtin::load()?;
    if !(0.0..=1.0).contains(&args.wide) {
        bail!("--wide is a share of windows, in [0, 1]");
    }
    if !(0.0..=1.0).contains(&args.random_share) {
        bail!("--random-share is a share of windows, in [0, 1]");
    }
    if !(0.0..=std::f64::consts::PI).contains(&args.turn) {
        bail!("--turn is an angle in [0, π] rad");
    }
    let data = SceneRanges {
        size: a.size,
        wide: args.wide,
        gestures: training_gestures(),
        random_share: args.random_share,
        whole_cycle: args.whole_cycle,
        turn_rad: args.turn,
        ..SceneRanges::default()
    };
    for (flag, w) in [("--nll-weight", args.nll_weight), ("--depth-weight", args.depth_weight), ("--mask-weight", args.mask_weight)] {
        if !(w.is_finite() && w >= 0.0) {
            bail!("{flag} must be finite and ≥ 0 (got {w})");
        }
    }
    let weights = KeyLossWeights { nll_weight: args.nll_weight, depth_weight: args.depth_weight, mask_weight: args.mask_weight };
    let tcfg =
        TrainConfig { width: a.width, size: a.size, batch: a.batch, steps: a.steps, lr: a.lr, seed: a.seed, ..TrainConfig::default() };
    let (ck_w, ck_j) = (a.out.join("checkpoint.safetensors"), a.out.join("checkpoint.json"));
    let mut losses = vec![];
    let mut trainer = if ck_j.exists() && !a.restart {
        let ck: Checkpoint = serde_json::from_slice(&std::fs::read(&ck_j)?).with_context(|| format!("reading {}", ck_j.display()))?;
        let same = TrainConfig { steps: ck.train.steps, ..tcfg.clone() } == ck.train;
        if !same
            || ck.data != data
            || ck.loss != weights
            || ck.train_samples != a.train_samples
            || ck.data_seed != a.data_seed
            || ck.init_weights != args.init_weights
        {
            bail!("{} was made with other settings; pass the same flags, or --restart", ck_j.display());
        }
        let bytes = std::fs::read(&ck_w).with_context(|| format!("reading {}", ck_w.display()))?;
        losses = ck.losses;
        eprintln!("resuming at step {}", ck.step);
        KeyTrainer::resume(tcfg.clone(), weights, &bytes, ck.step)?
    } else if let Some(init) = &args.init_weights {
        let bytes = std::fs::read(init).with_context(|| format!("reading {}", init.display()))?;
        KeyTrainer::resume(tcfg.clone(), weights, &bytes, 0).with_context(|| format!("starting from {}", init.display()))?
    } else {
        KeyTrainer::new(tcfg.clone(), weights)
    };
    let t_data = Instant::now();
    let set = generate_with_bar(a.train_samples, "train set", |r| generate_keys(&model, &data, a.data_seed, r));
    let data_s = t_data.elapsed().as_secs_f64();
    if set.is_empty() {
        bail!("the simulator produced no usable training window");
    }
    eprintln!("{} training windows in {data_s:.1} s; {} parameters", set.len(), parameter_count(&trainer.inner.model));
    let save_ck = |tr: &KeyTrainer, losses: &[f64]| -> Result<()> {
        write_atomic(&ck_w, &tr.inner.weights()?, true)?;
        let ck = Checkpoint {
            step: tr.inner.step,
            train: tcfg.clone(),
            loss: weights,
            data: data.clone(),
            train_samples: a.train_samples,
            data_seed: a.data_seed,
            init_weights: args.init_weights.clone(),
            losses: losses.to_vec(),
        };
        write_atomic(&ck_j, &serde_json::to_vec_pretty(&ck)?, true)
    };
    let start_step = trainer.inner.step;
    let train_s = run_steps(
        &mut trainer,
        a,
        (start_step, &mut losses),
        |t| {
            let l = t.step(&set)?;
            Ok((t.inner.step, l))
        },
        save_ck,
    )?;
    let info = NetInfo { width: a.width, size: a.size, margin: data.margin };
    write_atomic(&final_path, &save(&trainer.inner.model)?, a.force)?;
    write_atomic(&final_path.with_extension("json"), &serde_json::to_vec_pretty(&info)?, true)?;
    // Scores with the saved weights, as a user would load them.
    let net = KeypointNet::load(&final_path)?;
    let held = generate_with_bar(a.eval_samples, "held out", |r| generate_keys(&model, &held_out_ranges(a.size), EVAL_SEED, r));
    let wide = generate_with_bar(a.eval_samples, "held out, wide", |r| generate_keys(&model, &held_out_wide_ranges(a.size), EVAL_SEED, r));
    let turned =
        generate_with_bar(a.eval_samples, "held out, turned", |r| generate_keys(&model, &held_out_turned_ranges(a.size), EVAL_SEED, r));
    let (on_held, on_wide, on_train) = (net.evaluate(&held)?, net.evaluate(&wide)?, net.evaluate(&set[..set.len().min(200)])?);
    let on_turned = net.evaluate(&turned)?;
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len().max(1) as f64;
    let report = serde_json::json!({
        "weights": final_path, "parameters": parameter_count(&trainer.inner.model),
        "train_windows": set.len(), "steps": trainer.inner.step, "steps_this_run": trainer.inner.step - start_step, "batch": a.batch,
        "seconds_data": data_s, "seconds_train": train_s,
        "loss_first_50": mean(&losses[..losses.len().min(50)]), "loss_last_50": mean(&losses[losses.len().saturating_sub(50)..]),
        "train": on_train, "held_out_windows": held.len(), "held_out": on_held, "held_out_wide": on_wide, "held_out_turned": on_turned,
        "init_weights": args.init_weights,
    });
    write_atomic(&a.out.join("report.json"), &serde_json::to_vec_pretty(&report)?, true)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{} steps in {train_s:.0} s (data {data_s:.0} s)", trainer.inner.step);
        print_scores("train (first 200)", &on_train);
        print_scores(&format!("held out ({} windows)", held.len()), &on_held);
        print_scores(&format!("held out, crops widened ({} windows)", wide.len()), &on_wide);
        print_scores(&format!("held out, hands turned ({} windows)", turned.len()), &on_turned);
        println!("weights: {}", final_path.display());
    }
    Ok(())
}

fn eval(a: &EvalArgs) -> Result<()> {
    if a.samples == 0 {
        bail!("--samples must be at least 1");
    }
    let path = a.weights.clone().unwrap_or_else(|| PathBuf::from(SHIPPED_KEYNET));
    let net = KeypointNet::load(&path).with_context(|| format!("loading the keypoint network from {}", path.display()))?;
    let model = hand_model::builtin::load()?;
    let held = generate_with_bar(a.samples, "held out", |r| generate_keys(&model, &held_out_ranges(net.info.size), a.seed, r));
    let wide = generate_with_bar(a.samples, "held out, wide", |r| generate_keys(&model, &held_out_wide_ranges(net.info.size), a.seed, r));
    let turned =
        generate_with_bar(a.samples, "held out, turned", |r| generate_keys(&model, &held_out_turned_ranges(net.info.size), a.seed, r));
    let (s, w, t) = (net.evaluate(&held)?, net.evaluate(&wide)?, net.evaluate(&turned)?);
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"weights": path, "windows": held.len(), "seed": a.seed, "scores": s, "scores_wide": w, "scores_turned": t})
            )?
        );
    } else {
        print_scores(&format!("held out ({} windows, seed {})", held.len(), a.seed), &s);
        print_scores(&format!("held out, crops widened up to 3× ({} windows)", wide.len()), &w);
        print_scores(
            &format!("held out, hands turned up to ±{HELD_OUT_TURN_RAD} rad, anywhere in the cycle ({} windows)", turned.len()),
            &t,
        );
    }
    Ok(())
}
