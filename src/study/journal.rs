//! The record of a study run: one JSON line per finished sample (flushed as it finishes), next
//! to the settings it was started with. An interrupted run keeps every finished sample and a
//! rerun with the same settings skips them; `--shard i/N` runs the samples with index ≡ i
//! (mod N), and [`Journal::merge`] joins the shards' records. Tables are computed from the
//! records sorted by (group, row, sample), so they are the same for any thread count, shard
//! split or interruption.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::de::DeserializeOwned;
use serde::Serialize;

/// Why a study could not run or be merged.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// Reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A settings or record file that does not parse.
    #[error("{path}: {message}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The folder holds a run with other settings.
    #[error("{0} was started with other settings (pass --force to start over, or use another folder)")]
    SettingsDiffer(PathBuf),
    /// Shards to merge were run with different settings.
    #[error("{0} was run with settings different from the first input's")]
    ShardsDiffer(PathBuf),
    /// The same sample with two different results.
    #[error("sample {sample} of ({group}, {row}) has two different results in the inputs")]
    Conflict {
        /// Its group.
        group: String,
        /// Its row.
        row: String,
        /// Its index.
        sample: usize,
    },
    /// Samples missing from a merge.
    #[error("{missing} of {total} samples are missing (first: sample {first} of ({group}, {row})); run the missing shards")]
    Incomplete {
        /// How many.
        missing: usize,
        /// Of.
        total: usize,
        /// The first one's index.
        first: usize,
        /// Its group.
        group: String,
        /// Its row.
        row: String,
    },
    /// `--shard` outside 0 ≤ i < N.
    #[error("shard {index}/{count}: need 0 ≤ i < N")]
    BadShard {
        /// i.
        index: usize,
        /// N.
        count: usize,
    },
    /// A fit or simulation failed.
    #[error("{0}")]
    Sample(String),
}

/// Which samples this process runs: index ≡ `index` (mod `count`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// i.
    pub index: usize,
    /// N.
    pub count: usize,
}

impl Shard {
    /// All samples.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Checked `i/N`.
    pub fn new(index: usize, count: usize) -> Result<Self, StudyError> {
        if count == 0 || index >= count {
            return Err(StudyError::BadShard { index, count });
        }
        Ok(Self { index, count })
    }

    /// Whether sample `i` is this shard's.
    pub fn has(&self, i: usize) -> bool {
        i % self.count == self.index
    }
}

/// One finished sample.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Record<R> {
    /// The group (a σ, a scene type).
    pub group: String,
    /// The row (an objective or solver).
    pub row: String,
    /// The sample's index.
    pub sample: usize,
    /// Its result.
    pub result: R,
}

/// (group, row, sample).
pub type Key = (String, String, usize);

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StudyError + '_ {
    move |source| StudyError::Io { path: path.to_path_buf(), source }
}

/// A study's records in a folder: `<name>.settings.json` and `<name>.jsonl`.
#[derive(Debug)]
pub struct Journal<R> {
    done: BTreeMap<Key, R>,
    file: Mutex<std::fs::File>,
    path: PathBuf,
}

impl<R: Serialize + DeserializeOwned + Clone> Journal<R> {
    /// Opens (creating `dir`) the records of study `name` started with `settings`. With
    /// `force` earlier records are discarded; otherwise a folder holding the same settings is
    /// resumed (a torn last line is dropped) and one holding other settings is refused.
    pub fn open<S: Serialize>(dir: &Path, name: &str, settings: &S, force: bool) -> Result<Self, StudyError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let (spath, path) = (dir.join(format!("{name}.settings.json")), dir.join(format!("{name}.jsonl")));
        let want = serde_json::to_value(settings).map_err(|e| StudyError::Corrupt { path: spath.clone(), message: e.to_string() })?;
        let mut done = BTreeMap::new();
        if spath.exists() && !force {
            if read_settings(&spath)? != want {
                return Err(StudyError::SettingsDiffer(dir.to_path_buf()));
            }
            if path.exists() {
                done = read_records::<R>(&path, true)?;
            }
        } else {
            let text = serde_json::to_vec_pretty(&want).map_err(|e| StudyError::Corrupt { path: spath.clone(), message: e.to_string() })?;
            std::fs::write(&spath, text).map_err(io(&spath))?;
        }
        // Rewrite the readable records (drops a torn line) into a temporary file, swap it in
        // (an interruption here loses nothing), and append from there.
        let mut text = String::new();
        for ((group, row, sample), result) in &done {
            let rec = Record { group: group.clone(), row: row.clone(), sample: *sample, result: result.clone() };
            text += &serde_json::to_string(&rec).map_err(|e| StudyError::Sample(e.to_string()))?;
            text.push('\n');
        }
        let tmp = dir.join(format!(".{name}.jsonl.tmp-{}", std::process::id()));
        std::fs::write(&tmp, text).map_err(io(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io(&path))?;
        let file = std::fs::OpenOptions::new().append(true).open(&path).map_err(io(&path))?;
        Ok(Self { done, file: Mutex::new(file), path })
    }

    /// The finished samples (kept across interruptions).
    pub fn done(&self) -> &BTreeMap<Key, R> {
        &self.done
    }

    /// Whether (group, row, sample) is finished.
    pub fn has(&self, group: &str, row: &str, sample: usize) -> bool {
        self.done.contains_key(&(group.to_string(), row.to_string(), sample))
    }

    /// Appends one finished sample (thread-safe; flushed before returning).
    pub fn append(&self, rec: &Record<R>) -> Result<(), StudyError> {
        let line = serde_json::to_string(rec).map_err(|e| StudyError::Sample(e.to_string()))?;
        let mut f = self.file.lock().unwrap_or_else(|e| e.into_inner());
        writeln!(f, "{line}").and_then(|_| f.flush()).map_err(io(&self.path))
    }

    /// All records after a run: the earlier ones and `new`.
    pub fn finish(self, new: Vec<Record<R>>) -> BTreeMap<Key, R> {
        let mut all = self.done;
        for r in new {
            all.insert((r.group, r.row, r.sample), r.result);
        }
        all
    }

    /// The records of several shards' folders of study `name`: their settings must be equal
    /// (returned) and a sample present twice must agree.
    pub fn merge(dirs: &[PathBuf], name: &str) -> Result<(serde_json::Value, BTreeMap<Key, R>), StudyError>
    where
        R: PartialEq,
    {
        let mut settings: Option<serde_json::Value> = None;
        let mut all: BTreeMap<Key, R> = BTreeMap::new();
        for d in dirs {
            let s = read_settings(&d.join(format!("{name}.settings.json")))?;
            match &settings {
                Some(first) if *first != s => return Err(StudyError::ShardsDiffer(d.clone())),
                None => settings = Some(s),
                _ => {}
            }
            let recs: BTreeMap<Key, R> = read_records(&d.join(format!("{name}.jsonl")), false)?;
            for (k, v) in recs {
                if let Some(old) = all.get(&k) {
                    if *old != v {
                        return Err(StudyError::Conflict { group: k.0, row: k.1, sample: k.2 });
                    }
                }
                all.insert(k, v);
            }
        }
        Ok((settings.unwrap_or(serde_json::Value::Null), all))
    }
}

fn read_settings(path: &Path) -> Result<serde_json::Value, StudyError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text)
        .map_err(|e| StudyError::Corrupt { path: path.to_path_buf(), message: format!("not a study settings file: {e}") })
}

/// The records of a `.jsonl` file. A last line that does not parse is an interrupted write
/// (dropped when `torn_ok`); a bad line before it is corruption.
fn read_records<R: DeserializeOwned>(path: &Path, torn_ok: bool) -> Result<BTreeMap<Key, R>, StudyError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let mut out = BTreeMap::new();
    for (n, l) in lines.iter().enumerate() {
        match serde_json::from_str::<Record<R>>(l) {
            Ok(r) => {
                out.insert((r.group, r.row, r.sample), r.result);
            }
            Err(_) if torn_ok && n + 1 == lines.len() && !text.ends_with('\n') => {}
            Err(e) => return Err(StudyError::Corrupt { path: path.to_path_buf(), message: format!("line {}: {e}", n + 1) }),
        }
    }
    Ok(out)
}

/// Checks that every (group, row, sample < samples) is in `records`.
pub fn check_complete<R>(records: &BTreeMap<Key, R>, groups: &[String], rows: &[String], samples: usize) -> Result<(), StudyError> {
    let total = groups.len() * rows.len() * samples;
    let mut missing = vec![];
    for g in groups {
        for r in rows {
            for i in 0..samples {
                if !records.contains_key(&(g.clone(), r.clone(), i)) {
                    missing.push((g.clone(), r.clone(), i));
                }
            }
        }
    }
    match missing.first() {
        None => Ok(()),
        Some((g, r, i)) => Err(StudyError::Incomplete { missing: missing.len(), total, first: *i, group: g.clone(), row: r.clone() }),
    }
}

/// The mean of `f` over the samples of (group, row), in sample order, and their count.
pub fn cell_mean<R>(records: &BTreeMap<Key, R>, group: &str, row: &str, f: impl Fn(&R) -> f64) -> (f64, usize) {
    let vals: Vec<f64> = records.iter().filter(|((g, r, _), _)| g == group && r == row).map(|(_, v)| f(v)).collect();
    let n = vals.len();
    (if n == 0 { f64::NAN } else { vals.iter().sum::<f64>() / n as f64 }, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("evhandfit-journal-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&d).ok();
        d
    }

    fn rec(sample: usize, v: f64) -> Record<f64> {
        Record { group: "g".into(), row: "r".into(), sample, result: v }
    }

    #[test]
    fn a_reopened_journal_keeps_its_records_and_drops_a_torn_line() {
        let d = tmp("reopen");
        let j = Journal::<f64>::open(&d, "s", &"settings", false).unwrap();
        j.append(&rec(0, 1.5)).unwrap();
        j.append(&rec(3, 2.5)).unwrap();
        drop(j);
        // An interrupted write.
        let mut f = std::fs::OpenOptions::new().append(true).open(d.join("s.jsonl")).unwrap();
        write!(f, "{{\"group\":\"g\",\"ro").unwrap();
        drop(f);
        let j = Journal::<f64>::open(&d, "s", &"settings", false).unwrap();
        assert_eq!(j.done().len(), 2);
        assert!(j.has("g", "r", 3) && !j.has("g", "r", 1));
        // Other settings are refused; --force starts over.
        assert!(matches!(Journal::<f64>::open(&d, "s", &"other", false), Err(StudyError::SettingsDiffer(_))));
        let j = Journal::<f64>::open(&d, "s", &"other", true).unwrap();
        assert!(j.done().is_empty());
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn a_corrupt_record_before_the_last_line_is_an_error() {
        let d = tmp("corrupt");
        Journal::<f64>::open(&d, "s", &1, false).unwrap().append(&rec(0, 1.0)).unwrap();
        let p = d.join("s.jsonl");
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, format!("not json\n{text}")).unwrap();
        let e = Journal::<f64>::open(&d, "s", &1, false).unwrap_err();
        assert!(matches!(e, StudyError::Corrupt { .. }) && e.to_string().contains("line 1"), "{e}");
        std::fs::write(d.join("s.settings.json"), "{").unwrap();
        assert!(matches!(Journal::<f64>::open(&d, "s", &1, false), Err(StudyError::Corrupt { .. })));
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn shards_merge_and_a_missing_or_conflicting_sample_is_named() {
        let (a, b) = (tmp("sh0"), tmp("sh1"));
        let ja = Journal::<f64>::open(&a, "s", &7, false).unwrap();
        let jb = Journal::<f64>::open(&b, "s", &7, false).unwrap();
        let sh = [Shard::new(0, 2).unwrap(), Shard::new(1, 2).unwrap()];
        for i in 0..4 {
            if sh[0].has(i) {
                ja.append(&rec(i, i as f64)).unwrap();
            } else {
                assert!(sh[1].has(i));
                jb.append(&rec(i, i as f64)).unwrap();
            }
        }
        let (s, all) = Journal::<f64>::merge(&[a.clone(), b.clone()], "s").unwrap();
        assert_eq!(s, serde_json::json!(7));
        let (g, r) = (vec!["g".to_string()], vec!["r".to_string()]);
        check_complete(&all, &g, &r, 4).unwrap();
        assert_eq!(cell_mean(&all, "g", "r", |v| *v), (1.5, 4));
        let e = check_complete(&all, &g, &r, 5).unwrap_err();
        assert!(e.to_string().contains("1 of 5") && e.to_string().contains("sample 4"), "{e}");
        jb.append(&rec(0, 9.0)).unwrap();
        assert!(matches!(Journal::<f64>::merge(&[a.clone(), b.clone()], "s"), Err(StudyError::Conflict { sample: 0, .. })));
        Journal::<f64>::open(&b, "s", &8, true).unwrap();
        assert!(matches!(Journal::<f64>::merge(&[a.clone(), b.clone()], "s"), Err(StudyError::ShardsDiffer(_))));
        assert!(matches!(Shard::new(2, 2), Err(StudyError::BadShard { .. })));
        std::fs::remove_dir_all(&a).ok();
        std::fs::remove_dir_all(&b).ok();
    }
}
