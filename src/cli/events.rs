//! `evhandfit events {info, convert}`.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use evhandfit::events::io::{self, text::TimeUnit, ReadOptions};
use evhandfit::events::{filters, StatsAccumulator};

/// Event-file subcommands.
#[derive(Debug, Subcommand)]
pub enum EventsCommand {
    /// Count, duration, rate, resolution and polarity balance of an event file (streamed).
    Info(InfoArgs),
    /// Any readable event file → `.npz`, `.aedat4` or text (by the output's extension).
    Convert(ConvertArgs),
}

/// How to read inputs whose format leaves something open.
#[derive(Debug, Args, Clone)]
pub struct ReadArgs {
    /// Units of text timestamps (default: detected — a decimal point means seconds).
    #[arg(long, value_enum)]
    pub time_unit: Option<TimeUnit>,
    /// Sensor size WxH for formats that may not store it (text, EVT without geometry, npz).
    #[arg(long, value_parser = parse_size)]
    pub sensor_size: Option<(u16, u16)>,
    /// Sort events whose times go backwards (stably) instead of refusing the file (the default
    /// for AEDAT4; npz, npy and text refuse unless this is given; EVT is always strict).
    #[arg(long, conflicts_with = "no_sort")]
    pub sort: bool,
    /// Refuse an AEDAT4 file whose times go backwards instead of sorting it.
    #[arg(long)]
    pub no_sort: bool,
}

fn parse_size(s: &str) -> Result<(u16, u16), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("`{s}`: expected WxH, e.g. 346x260"))?;
    let p = |v: &str| v.trim().parse::<u16>().ok().filter(|&v| v > 0).ok_or_else(|| format!("`{v}` is not a positive size"));
    Ok((p(w)?, p(h)?))
}

impl ReadArgs {
    /// Reading options.
    pub fn options(&self) -> ReadOptions {
        let sort = match (self.sort, self.no_sort) {
            (true, _) => Some(true),
            (_, true) => Some(false),
            _ => None,
        };
        ReadOptions { text_time: self.time_unit, sensor_size: self.sensor_size, sort }
    }
}

/// `events info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// The event file.
    pub file: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub read: ReadArgs,
}

/// `events convert`.
#[derive(Debug, Args)]
pub struct ConvertArgs {
    /// Input event file (any supported format).
    pub input: PathBuf,
    /// Output: `.npz`, `.aedat4`, `.raw` (EVT 3.0), otherwise text (`t x y p`, µs).
    pub output: PathBuf,
    /// Remove hot pixels first.
    #[arg(long)]
    pub hot_pixels: bool,
    /// Apply the background-activity filter with this support time (µs).
    #[arg(long)]
    pub background_activity_us: Option<i64>,
    #[command(flatten)]
    pub read: ReadArgs,
}

pub fn run(cmd: EventsCommand) -> Result<()> {
    match cmd {
        EventsCommand::Info(a) => {
            let format = io::detect(&a.file)?;
            let opts = a.read.options();
            let mut acc = StatsAccumulator::default();
            // Sorting reads the file whole; otherwise it is streamed.
            let backward_steps = if opts.sorts(format) {
                let r = io::read_counted(&a.file, &opts).with_context(|| format!("reading {}", a.file.display()))?;
                acc.add(&evhandfit::events::EventStream::new(r.stream.width, r.stream.height).as_window());
                acc.add(&r.stream.as_window());
                Some(r.backward_steps)
            } else {
                let mut src = io::open(&a.file, &opts).with_context(|| format!("opening {}", a.file.display()))?;
                let (w, h) = src.sensor_size();
                acc.add(&evhandfit::events::EventStream::new(w, h).as_window());
                while let Some(chunk) = src.next_chunk().with_context(|| format!("reading {}", a.file.display()))? {
                    acc.add(&chunk.as_window());
                }
                None
            };
            let st = acc.finish();
            if a.json {
                let v = serde_json::json!({ "file": a.file, "format": format, "stats": st, "backward_steps_sorted": backward_steps });
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!("file        {}", a.file.display());
                println!("format      {format:?}");
                println!("resolution  {}×{}", st.width, st.height);
                println!("events      {}", st.count);
                if let (Some(a0), Some(a1)) = (st.t_first_us, st.t_last_us) {
                    println!("time        {a0} … {a1} µs ({:.6} s)", st.duration_s);
                }
                println!("rate        {:.3} Mev/s", st.rate_ev_per_s * 1e-6);
                println!("polarity    {} ON / {} OFF ({:.1} % ON)", st.on, st.off, 100.0 * st.on_fraction);
                match backward_steps {
                    Some(0) => println!("order       in time order"),
                    Some(n) => println!("order       {n} backward time steps in the file, sorted (stable)"),
                    None => println!("order       in time order (checked)"),
                }
            }
            Ok(())
        }
        EventsCommand::Convert(a) => {
            if a.input == a.output {
                bail!("input and output are the same file");
            }
            let mut s = io::read(&a.input, &a.read.options()).with_context(|| format!("reading {}", a.input.display()))?;
            let n0 = s.len();
            if a.hot_pixels {
                s = filters::HotPixels::default().apply(&s);
            }
            if let Some(us) = a.background_activity_us {
                s = filters::BackgroundActivity { support_us: us }.apply(&s);
            }
            io::write(&a.output, &s).with_context(|| format!("writing {}", a.output.display()))?;
            eprintln!("wrote {} events ({} read) to {}", s.len(), n0, a.output.display());
            Ok(())
        }
    }
}
