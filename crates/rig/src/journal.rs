//! The crash-safe capture journal and atomic photograph files.
//!
//! `journal.log` is an append-only file of one record per line:
//! `<checksum> <json>\n`, the checksum being the first 16 hex digits of the
//! BLAKE3 hash of the JSON. Every append is followed by `fsync`, so a
//! record on disk is complete or detectably torn. On opening, a torn tail
//! (power lost mid-write) is cut off; a damaged record in the middle is an
//! error. The first record is a [`Record::Header`] with the hash of the
//! plan; a session whose plan hash differs is refused.
//!
//! Photographs are moved into place with [`store_atomically`]: `fsync` of
//! the file, `rename` to its final name, `fsync` of the directory, and only
//! then the journal record with the file's checksum.

use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};

/// Journal format version.
pub const JOURNAL_VERSION: u32 = 1;

/// A journal or photograph-storage problem.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum JournalError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A record before the last one is damaged.
    #[error("{path}: line {line}: damaged record ({reason})")]
    Damaged {
        /// The journal.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// The journal belongs to another plan.
    #[error("{path}: this session was captured with another configuration (plan {found}, now {expected}); refusing to mix them: use a new session directory or the original configuration")]
    PlanChanged {
        /// The journal.
        path: PathBuf,
        /// Plan hash in the journal.
        found: String,
        /// Plan hash of the configuration given now.
        expected: String,
    },
    /// A journal opened for reading only (by a worker) cannot be written.
    #[error("{path}: opened for reading only (the capture engine holding the session writes it)")]
    ReadOnly {
        /// The journal.
        path: PathBuf,
    },
}

impl JournalError {
    /// A durable-write failure of `hemi::files` as the journal's own.
    pub(crate) fn from_file_error(e: hemi::Error) -> JournalError {
        match e {
            hemi::Error::Io { path, source } => JournalError::Io { path, source },
            other => JournalError::Io {
                path: PathBuf::new(),
                source: std::io::Error::other(other.to_string()),
            },
        }
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> JournalError + '_ {
    move |source| JournalError::Io {
        path: path.into(),
        source,
    }
}

/// The longest journal record read back: records are a few hundred bytes
/// (a configuration's text in the header, a few kilobytes).
pub const MAX_RECORD_BYTES: u64 = 1 << 20;

/// The good records of `path` (none when it does not exist), the length
/// they take, and whether a torn last record follows them. A damaged
/// record before the last one is an error.
fn read_records(path: &Path) -> Result<(Vec<Record>, u64, bool), JournalError> {
    let mut records = Vec::new();
    let mut good_len = 0u64;
    if !path.exists() {
        return Ok((records, good_len, false));
    }
    let f = File::open(path).map_err(io(path))?;
    let mut reader = BufReader::new(f);
    let mut line_no = 0;
    let mut buf = String::new();
    let mut torn = false;
    loop {
        buf.clear();
        // A record is a few hundred bytes; a longer line is damage, and
        // reading it whole could take any amount of memory.
        let n = (&mut reader)
            .take(MAX_RECORD_BYTES + 1)
            .read_line(&mut buf)
            .map_err(io(path))?;
        if n == 0 {
            break;
        }
        line_no += 1;
        if n as u64 > MAX_RECORD_BYTES {
            return Err(JournalError::Damaged {
                path: path.into(),
                line: line_no,
                reason: format!("a record longer than {MAX_RECORD_BYTES} bytes"),
            });
        }
        let parsed = (|| {
            let line = buf.strip_suffix('\n').ok_or("no end of line")?;
            let (sum, json) = line.split_once(' ').ok_or("no checksum")?;
            if checksum(json) != sum {
                return Err("checksum mismatch");
            }
            serde_json::from_str::<Record>(json).map_err(|_| "not a record")
        })();
        if torn {
            return Err(JournalError::Damaged {
                path: path.into(),
                line: line_no - 1,
                reason: "damaged record followed by more records".into(),
            });
        }
        match parsed {
            Ok(r) => {
                records.push(r);
                good_len += n as u64;
            }
            Err(_) => torn = true,
        }
    }
    Ok((records, good_len, torn))
}

/// One file of a stored photograph.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StoredFile {
    /// Path relative to the session directory.
    pub path: PathBuf,
    /// BLAKE3 of the contents, hex.
    pub blake3: String,
    /// Size in bytes.
    pub bytes: u64,
}

/// A journal record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case")]
pub enum Record {
    /// First record: what the session captures.
    Header {
        /// [`JOURNAL_VERSION`].
        version: u32,
        /// Hash of the plan (what decides the photographs).
        plan_hash: String,
        /// The configuration as TOML, for the record.
        config: String,
    },
    /// A photograph safely stored.
    Shot {
        /// The shot's key (see `plan::ShotKey::id`).
        key: String,
        /// Its files.
        files: Vec<StoredFile>,
        /// Camera clock when it was stored, nanoseconds.
        clock_ns: u64,
    },
    /// A stored photograph found damaged: it is taken again.
    Invalidate {
        /// The shot's key.
        key: String,
        /// What was wrong.
        reason: String,
    },
    /// A recovery step or another incident.
    Incident {
        /// What happened (`busy`, `reopen`, `usb-reset`, `restart-worker`, ...).
        kind: String,
        /// Details.
        detail: String,
        /// Camera clock, nanoseconds.
        clock_ns: u64,
    },
    /// A side's photographs are complete.
    SideDone {
        /// The side.
        side: hemi::Side,
    },
    /// The side check's verdict on a confirmed monitor move.
    SideCheck {
        /// The side the operator confirmed.
        side: hemi::Side,
        /// The side the light appeared to come from, if judged.
        apparent: Option<hemi::Side>,
        /// Agreement with each side's predicted response, best first.
        scores: Vec<(hemi::Side, f64)>,
        /// Why the side was refused; `None` when accepted.
        refusal: Option<String>,
        /// Camera clock, nanoseconds.
        clock_ns: u64,
    },
}

/// The open journal.
pub struct Journal {
    path: PathBuf,
    /// `None` when opened for reading only.
    file: Option<File>,
    records: Vec<Record>,
    last_clock_ns: Option<u64>,
}

fn clock_of(r: &Record) -> Option<u64> {
    match r {
        Record::Shot { clock_ns, .. }
        | Record::Incident { clock_ns, .. }
        | Record::SideCheck { clock_ns, .. } => Some(*clock_ns),
        _ => None,
    }
}

/// `first`, the first record of the journal at `path`, must be the header
/// of the plan hashing to `plan_hash`.
fn check_header(path: &Path, first: &Record, plan_hash: &str) -> Result<(), JournalError> {
    match first {
        Record::Header {
            plan_hash: found, ..
        } if found != plan_hash => Err(JournalError::PlanChanged {
            path: path.into(),
            found: found.clone(),
            expected: plan_hash.into(),
        }),
        Record::Header { .. } => Ok(()),
        _ => Err(JournalError::Damaged {
            path: path.into(),
            line: 1,
            reason: "the first record is not a header".into(),
        }),
    }
}

fn checksum(json: &str) -> String {
    blake3::hash(json.as_bytes()).to_hex()[..16].to_string()
}

impl Journal {
    /// Opens `path` (creating it with a header when absent) for a session
    /// whose plan hashes to `plan_hash`. A torn last record (a crash in the
    /// middle of a write) is cut off.
    pub fn open(path: &Path, plan_hash: &str, config_toml: &str) -> Result<Journal, JournalError> {
        let (records, good_len, torn) = read_records(path)?;
        if torn {
            tracing::warn!(path = %path.display(), "cutting a torn last journal record");
            let f = OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(io(path))?;
            f.set_len(good_len).map_err(io(path))?;
            f.sync_all().map_err(io(path))?;
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io(path))?;
        let mut journal = Journal {
            path: path.into(),
            file: Some(file),
            records: Vec::new(),
            last_clock_ns: records.iter().rev().find_map(clock_of),
        };
        match records.first() {
            None => {
                journal.append(Record::Header {
                    version: JOURNAL_VERSION,
                    plan_hash: plan_hash.into(),
                    config: config_toml.into(),
                })?;
                if let Some(dir) = path.parent() {
                    sync_dir(dir)?;
                }
            }
            Some(first) => {
                check_header(path, first, plan_hash)?;
                journal.records = records;
            }
        }
        Ok(journal)
    }

    /// Opens an existing journal for reading only, as a worker does while
    /// the capture engine holds the session: nothing is created, cut or
    /// written (a torn last record is skipped, not removed).
    pub fn open_read_only(path: &Path, plan_hash: &str) -> Result<Journal, JournalError> {
        let (records, _, _) = read_records(path)?;
        let first = records.first().ok_or_else(|| JournalError::Damaged {
            path: path.into(),
            line: 1,
            reason: "no header: not a session journal".into(),
        })?;
        check_header(path, first, plan_hash)?;
        Ok(Journal {
            path: path.into(),
            file: None,
            last_clock_ns: records.iter().rev().find_map(clock_of),
            records,
        })
    }

    /// Whether records can be appended.
    pub fn is_writable(&self) -> bool {
        self.file.is_some()
    }

    /// Appends a record and waits until it is on disk.
    pub fn append(&mut self, record: Record) -> Result<(), JournalError> {
        let json = serde_json::to_string(&record).expect("records serialise");
        let line = format!("{} {json}\n", checksum(&json));
        let Some(file) = self.file.as_mut() else {
            return Err(JournalError::ReadOnly {
                path: self.path.clone(),
            });
        };
        file.write_all(line.as_bytes()).map_err(io(&self.path))?;
        file.sync_data().map_err(io(&self.path))?;
        if let Some(t) = clock_of(&record) {
            self.last_clock_ns = Some(t);
        }
        // Photographs are tracked by the session and incidents are only
        // read back from the file; keeping either here would make memory
        // grow with every shot or fault of a long capture.
        if !matches!(record, Record::Shot { .. } | Record::Incident { .. }) {
            self.records.push(record);
        }
        Ok(())
    }

    /// Every record read on opening (until [`Journal::forget_photographs`])
    /// plus those appended since, except appended photographs and
    /// incidents, oldest first.
    pub fn records(&self) -> &[Record] {
        &self.records
    }

    /// The journal's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The stored photographs in effect when the journal was opened: each
    /// key's last `Shot` unless an
    /// `Invalidate` came after it, in the order they were first stored.
    pub fn shots(&self) -> Vec<(String, Vec<StoredFile>)> {
        let mut order: Vec<String> = Vec::new();
        let mut map: std::collections::HashMap<String, Option<Vec<StoredFile>>> =
            Default::default();
        for r in &self.records {
            match r {
                Record::Shot { key, files, .. } => {
                    if !map.contains_key(key) {
                        order.push(key.clone());
                    }
                    map.insert(key.clone(), Some(files.clone()));
                }
                Record::Invalidate { key, .. } => {
                    map.insert(key.clone(), None);
                }
                _ => {}
            }
        }
        order
            .into_iter()
            .filter_map(|k| map.remove(&k).flatten().map(|f| (k, f)))
            .collect()
    }

    /// Drops the photograph, invalidation and incident records read on
    /// opening (after the session has taken what it needs from
    /// [`Journal::shots`]), so a resumed long capture does not carry them.
    pub fn forget_photographs(&mut self) {
        self.records.retain(|r| {
            !matches!(
                r,
                Record::Shot { .. } | Record::Invalidate { .. } | Record::Incident { .. }
            )
        });
        self.records.shrink_to_fit();
    }

    /// Camera clock of the last record that has one.
    pub fn last_clock(&self) -> Option<std::time::Duration> {
        self.last_clock_ns.map(std::time::Duration::from_nanos)
    }
}

/// `fsync` of a directory, so a rename inside it is durable.
pub fn sync_dir(dir: &Path) -> Result<(), JournalError> {
    hemi::files::sync_dir(dir).map_err(JournalError::from_file_error)
}

/// BLAKE3 of a file, hex.
pub fn hash_file(path: &Path) -> Result<(String, u64), JournalError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    Ok((
        blake3::hash(&bytes).to_hex().to_string(),
        bytes.len() as u64,
    ))
}

/// Moves `src` to `dest` durably: fsync, rename, fsync of the directory.
/// Returns the stored file's checksum and size.
pub fn store_atomically(
    src: &Path,
    dest: &Path,
    session_dir: &Path,
) -> Result<StoredFile, JournalError> {
    let (hash, bytes) = hash_file(src)?;
    File::open(src)
        .and_then(|f| f.sync_all())
        .map_err(io(src))?;
    let dir = dest.parent().expect("photograph paths have a directory");
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    std::fs::rename(src, dest).map_err(io(dest))?;
    sync_dir(dir)?;
    Ok(StoredFile {
        path: dest.strip_prefix(session_dir).unwrap_or(dest).to_path_buf(),
        blake3: hash,
        bytes,
    })
}

/// Writes `bytes` to `dest` atomically ([`hemi::files::write_atomically`]).
pub fn write_atomically(dest: &Path, bytes: &[u8]) -> Result<(), JournalError> {
    hemi::files::write_atomically(dest, bytes).map_err(JournalError::from_file_error)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shot(key: &str) -> Record {
        Record::Shot {
            key: key.into(),
            files: vec![],
            clock_ns: 5,
        }
    }

    #[test]
    fn forgetting_photographs_keeps_sides_and_clock() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal.log");
        {
            let mut j = Journal::open(&path, "plan-a", "").unwrap();
            j.append(shot("a")).unwrap();
            j.append(Record::SideDone {
                side: hemi::Side::Back,
            })
            .unwrap();
            // Appended photographs are not kept in memory, the clock is.
            assert_eq!(j.records().len(), 2);
            assert_eq!(j.last_clock(), Some(std::time::Duration::from_nanos(5)));
        }
        let mut j = Journal::open(&path, "plan-a", "").unwrap();
        assert_eq!(j.shots().len(), 1);
        j.forget_photographs();
        assert!(j.shots().is_empty());
        assert_eq!(j.records().len(), 2);
        assert_eq!(j.last_clock(), Some(std::time::Duration::from_nanos(5)));
    }

    #[test]
    fn a_reader_neither_cuts_nor_writes_and_a_giant_line_is_damage() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal.log");
        {
            let mut j = Journal::open(&path, "plan-a", "").unwrap();
            j.append(shot("a")).unwrap();
        }
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"0123456789abcdef {\"type\":\"sh").unwrap();
        drop(f);
        let before = std::fs::read(&path).unwrap();
        let mut r = Journal::open_read_only(&path, "plan-a").unwrap();
        assert_eq!(r.shots().len(), 1);
        assert!(!r.is_writable());
        let err = r.append(shot("b")).unwrap_err();
        assert!(matches!(err, JournalError::ReadOnly { .. }), "{err}");
        assert_eq!(std::fs::read(&path).unwrap(), before, "a reader changed it");
        // A line longer than any record is refused without reading it whole.
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"\n").unwrap();
        f.write_all(&vec![b'x'; MAX_RECORD_BYTES as usize + 10])
            .unwrap();
        f.write_all(b"\n").unwrap();
        drop(f);
        let err = Journal::open_read_only(&path, "plan-a").err().unwrap();
        assert!(err.to_string().contains("longer than"), "{err}");
    }

    #[test]
    fn torn_tail_is_cut_and_plan_change_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("journal.log");
        {
            let mut j = Journal::open(&path, "plan-a", "").unwrap();
            j.append(shot("a")).unwrap();
            j.append(shot("b")).unwrap();
        }
        // Power lost in the middle of the third record.
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"0123456789abcdef {\"type\":\"sh").unwrap();
        drop(f);
        let mut j = Journal::open(&path, "plan-a", "").unwrap();
        assert_eq!(j.shots().len(), 2);
        j.append(Record::Invalidate {
            key: "a".into(),
            reason: "test".into(),
        })
        .unwrap();
        j.append(shot("c")).unwrap();
        drop(j);
        let j = Journal::open(&path, "plan-a", "").unwrap();
        let keys: Vec<String> = j.shots().into_iter().map(|(k, _)| k).collect();
        assert_eq!(keys, vec!["b", "c"]);
        let e = Journal::open(&path, "plan-b", "")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("another configuration"), "{e}");
        // A damaged record in the middle is an error, not silently dropped.
        let text = std::fs::read_to_string(&path).unwrap();
        let broken = text.replacen("\"b\"", "\"x\"", 1);
        std::fs::write(&path, broken).unwrap();
        let e = Journal::open(&path, "plan-a", "")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("damaged"), "{e}");
    }
}
