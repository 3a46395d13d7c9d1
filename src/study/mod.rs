//! The paper's fitting studies: [`noise`], the σ-noise ablation (and, with other
//! rows, the loss ablation); [`flow`], mesh vs linear vs vertex flow. Each study is a set of
//! (group, row, sample) results kept in a [`journal::Journal`] (resumable, shardable,
//! mergeable) and summarised into tables ([`noise::markdown`], [`flow::markdown`]) and a
//! plot ([`plot`]).

pub mod flow;
pub mod journal;
pub mod noise;
pub mod plot;

use journal::{Journal, Record, Shard, StudyError};
use serde::de::DeserializeOwned;
use serde::Serialize;

/// The jobs that share one preparation (one simulation): sample `sample` of the (group, row)
/// keys listed (indices into the study's key list).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unit {
    /// The records' sample index.
    pub sample: usize,
    /// Its keys.
    pub keys: Vec<usize>,
}

/// Units of this shard (the u-th unit is the shard's when u ≡ i (mod N)) with their finished
/// jobs removed (and units left empty dropped).
pub fn pending<R: Serialize + DeserializeOwned + Clone>(
    journal: &Journal<R>,
    keys: &[(String, String)],
    units: &[Unit],
    shard: Shard,
) -> Vec<Unit> {
    units
        .iter()
        .enumerate()
        .filter(|(u, _)| shard.has(*u))
        .map(|(_, unit)| Unit {
            sample: unit.sample,
            keys: unit.keys.iter().copied().filter(|&k| !journal.has(&keys[k].0, &keys[k].1, unit.sample)).collect(),
        })
        .filter(|u| !u.keys.is_empty())
        .collect()
}

/// Runs the jobs of `todo` (from [`pending`]): `prepare(unit)` once per unit, then
/// `eval(&prepared, sample, k)` per key, each result appended to the journal as it finishes.
/// Units run in parallel (rayon); a result depends only on its indices, so the records are the
/// same on any thread count.
pub fn run_units<P, R>(
    journal: &Journal<R>,
    keys: &[(String, String)],
    todo: Vec<Unit>,
    prepare: &(dyn Fn(&Unit) -> Result<P, String> + Sync),
    eval: &(dyn Fn(&P, usize, usize) -> Result<R, String> + Sync),
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Record<R>>, StudyError>
where
    R: Serialize + DeserializeOwned + Clone + Send + Sync,
{
    use rayon::prelude::*;
    let done: Result<Vec<Vec<Record<R>>>, StudyError> = todo
        .into_par_iter()
        .map(|unit| {
            let p = prepare(&unit).map_err(StudyError::Sample)?;
            let mut out = vec![];
            for &k in &unit.keys {
                let result = eval(&p, unit.sample, k).map_err(StudyError::Sample)?;
                let rec = Record { group: keys[k].0.clone(), row: keys[k].1.clone(), sample: unit.sample, result };
                journal.append(&rec)?;
                progress();
                out.push(rec);
            }
            Ok(out)
        })
        .collect();
    Ok(done?.into_iter().flatten().collect())
}
