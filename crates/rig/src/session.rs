//! A session directory: the configuration, the journal, the photographs
//! and the dataset of one capture.
//!
//! ```text
//! SESSION/
//!   config.toml        the configuration the session was started with
//!   journal.log        the crash-safe journal (see [`crate::journal`])
//!   photos/<side>/...  the photographs, one directory per stage
//!   incoming/          where the camera writes before files are stored
//!   calibration/<side>.json   measured monitor responses
//!   response-curve.json  the camera's curve, when the plan calibrates it
//!   checks/            test photographs of the side checks
//!   dataset/           the merged dataset (hemi's layout)
//! ```
//!
//! [`Session::open`] creates or resumes one: a journal written for another
//! plan is refused, stored photographs are checked (every file's presence
//! and size, the last ones' checksums) and damaged ones are marked to be
//! taken again.

use crate::config::RigConfig;
use crate::journal::{hash_file, Journal, JournalError, Record};
use crate::plan::{Plan, PlanError};
use crate::stored::StoredPhotos;
use std::path::{Path, PathBuf};

/// How many of the most recent photographs get their checksum verified on
/// resume (older ones are checked for presence and size).
pub const VERIFY_LAST: usize = 8;

/// A session problem.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SessionError {
    /// Plan or disk problem.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// Journal problem (including a changed configuration).
    #[error(transparent)]
    Journal(#[from] JournalError),
    /// Another process holds the session.
    #[error(transparent)]
    Locked(#[from] hemi::lock::LockError),
}

/// The lock file that makes one process the session's owner.
pub const LOCK_FILE: &str = "session.lock";

/// An open session.
pub struct Session {
    /// The session directory.
    pub dir: PathBuf,
    /// The configuration.
    pub config: RigConfig,
    /// Its plan.
    pub plan: Plan,
    /// The journal.
    pub journal: Journal,
    /// Stored photographs by key (compact: see [`crate::StoredPhotos`]).
    pub stored: StoredPhotos,
    /// Photographs found damaged on opening (to be taken again).
    pub retake: Vec<String>,
    /// The session's lock, held while the session is open for writing.
    lock: Option<hemi::lock::DirLock>,
}

impl Session {
    /// Opens or creates the session at `dir` for `config`, as its one
    /// owner: the session's lock is taken before anything in it is opened,
    /// and a session another process holds is refused, naming it.
    pub fn open(dir: &Path, config: &RigConfig) -> Result<Session, SessionError> {
        let plan = Plan::from_config(config)?;
        let lock = hemi::lock::DirLock::acquire(dir, LOCK_FILE, "session")?;
        for sub in ["photos", "incoming", "calibration", "checks", "dataset"] {
            let p = dir.join(sub);
            std::fs::create_dir_all(&p).map_err(|source| JournalError::Io {
                path: p.clone(),
                source,
            })?;
        }
        let toml = config.to_toml();
        let journal = Journal::open(&dir.join("journal.log"), &plan.hash, &toml)?;
        let cfg_path = dir.join("config.toml");
        if !cfg_path.exists() {
            crate::journal::write_atomically(&cfg_path, toml.as_bytes())?;
        }
        let mut session = Session {
            dir: dir.into(),
            config: config.clone(),
            plan,
            journal,
            stored: StoredPhotos::default(),
            retake: Vec::new(),
            lock: Some(lock),
        };
        // Room for every photograph of the full plan, so the record does
        // not grow (and reallocate) during capture.
        let capacity = session.plan.estimate().n_photos as usize;
        session.stored = StoredPhotos::with_capacity(capacity);
        session.verify()?;
        // The journal's photograph records were read to verify them; the
        // record above is all the capture needs.
        session.journal.forget_photographs();
        Ok(session)
    }

    /// Opens the session at `dir` for reading only, as a worker does while
    /// the capture engine owns it: no lock, nothing created or written. The
    /// stored photographs are checked like [`Session::open`] does; damaged
    /// ones are left out and listed in [`Session::retake`].
    pub fn open_read_only(dir: &Path, config: &RigConfig) -> Result<Session, SessionError> {
        let plan = Plan::from_config(config)?;
        let journal = Journal::open_read_only(&dir.join("journal.log"), &plan.hash)?;
        let capacity = plan.estimate().n_photos as usize;
        let mut session = Session {
            dir: dir.into(),
            config: config.clone(),
            plan,
            journal,
            stored: StoredPhotos::with_capacity(capacity),
            retake: Vec::new(),
            lock: None,
        };
        session.verify()?;
        session.journal.forget_photographs();
        Ok(session)
    }

    /// Whether this process owns the session (opened for writing).
    pub fn is_owner(&self) -> bool {
        self.lock.is_some()
    }

    /// Checks the stored photographs; damaged ones are invalidated in the
    /// journal (when it is writable) and listed in [`Session::retake`].
    fn verify(&mut self) -> Result<(), SessionError> {
        let shots = self.journal.shots();
        let n = shots.len();
        for (i, (key, files)) in shots.into_iter().enumerate() {
            let full = i + VERIFY_LAST >= n;
            let mut problem = None;
            for f in &files {
                let path = self.dir.join(&f.path);
                match std::fs::metadata(&path) {
                    Err(_) => problem = Some(format!("{} is missing", f.path.display())),
                    Ok(m) if m.len() != f.bytes => {
                        problem = Some(format!(
                            "{} has {} bytes, the journal says {}",
                            f.path.display(),
                            m.len(),
                            f.bytes
                        ))
                    }
                    Ok(_) if full => match hash_file(&path) {
                        Ok((h, _)) if h != f.blake3 => {
                            problem =
                                Some(format!("{} does not match its checksum", f.path.display()))
                        }
                        Ok(_) => {}
                        Err(e) => problem = Some(e.to_string()),
                    },
                    Ok(_) => {}
                }
                if problem.is_some() {
                    break;
                }
            }
            match problem {
                Some(reason) => {
                    tracing::warn!(%key, %reason, "stored photograph damaged: it will be taken again");
                    if self.journal.is_writable() {
                        self.journal.append(Record::Invalidate {
                            key: key.clone(),
                            reason,
                        })?;
                    }
                    self.retake.push(key);
                }
                None => {
                    let paths: Vec<&Path> = files.iter().map(|f| f.path.as_path()).collect();
                    self.stored.insert(&key, &paths);
                }
            }
        }
        Ok(())
    }

    /// Sides the journal marks complete.
    pub fn sides_done(&self) -> Vec<hemi::Side> {
        self.journal
            .records()
            .iter()
            .filter_map(|r| match r {
                Record::SideDone { side } => Some(*side),
                _ => None,
            })
            .collect()
    }

    /// Each checked side's last side-check verdict in the journal, in the
    /// order the sides were first checked (what was measured is not kept).
    pub fn side_checks(&self) -> Vec<crate::side_check::SideCheck> {
        let mut out: Vec<crate::side_check::SideCheck> = Vec::new();
        for r in self.journal.records() {
            if let Record::SideCheck {
                side,
                apparent,
                scores,
                refusal,
                ..
            } = r
            {
                let check = crate::side_check::SideCheck {
                    expected: *side,
                    apparent: *apparent,
                    scores: scores.clone(),
                    measurement: None,
                    refusal: refusal.clone(),
                };
                crate::side_check::SideCheck::keep_latest(&mut out, check);
            }
        }
        out
    }

    /// The response curve this session's JPEG brackets are merged with:
    /// `[camera] response_curve` as configured, else the session's own
    /// [`crate::curve::CURVE_FILE`] when the plan calibrates one, else none
    /// (raw brackets need none).
    pub fn response_curve(&self) -> Option<PathBuf> {
        match &self.config.camera.response_curve {
            Some(path) => Some(path.clone()),
            None if self.plan.calibrates_curve => Some(self.dir.join(crate::curve::CURVE_FILE)),
            None => None,
        }
    }

    /// The image files of a stored photograph.
    pub fn image_files(&self, key: &str) -> Option<Vec<PathBuf>> {
        self.stored
            .files(key)
            .map(|files| files.iter().map(|f| self.dir.join(f)).collect())
    }
}
