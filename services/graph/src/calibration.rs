//! The close/far classifier the learner runs, as calibrated before exploring, and its
//! file (`calibration.json` in a run's folder; `--calibration F` reuses one).
//!
//! Two classifiers are trained on the same pairs: the paper's threshold on the
//! rotation-aligned distance, and the learned one ([`Learned`], logistic regression on
//! features of the pair, ≈ 1 ms a pair). The threshold prunes (the view index's search);
//! where the learned one is present, a node counts as close only if it confirms it, for
//! the snapshot rule and for homing targets alike, which keeps the robot from homing to
//! look-alike views far away.
//!
//! ```
//! use vg_graph::calibration::Calibration;
//! let distances = [0.5, 1.0, 3.0, 4.0];
//! let close = [true, true, false, false];
//! let c = Calibration::from_distances(&distances, &close, 0.1, "example").unwrap();
//! assert!(c.threshold > 1.0 && c.threshold < 3.0);
//! assert!(c.learned.is_none());
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};
use vg_vision::classifier::{FEATURES, Learned, Threshold, TrainError};

/// A calibrated classifier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// How the pairs were made (for reports).
    pub protocol: String,
    /// t_d as a distance, m: a pair is "close" when nearer than this.
    pub t_d_m: f64,
    /// Training pairs.
    pub pairs: usize,
    /// The paper's threshold on the aligned distance.
    pub threshold: f32,
    /// Its training error (`None`: given, not trained).
    pub threshold_train_error: Option<f64>,
    /// The learned classifier, if trained.
    pub learned: Option<Learned>,
    /// Its training error.
    pub learned_train_error: Option<f64>,
}

/// Why a calibration cannot be made, read or written.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The pairs cannot train a classifier.
    #[error("calibration: {0}")]
    Train(#[from] TrainError),
    /// The views cannot be compared (rings of different lengths, too few snapshots).
    #[error("calibration: {0}")]
    View(String),
    /// The file cannot be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// The file is not a calibration.
    #[error("{path}: not a calibration file: {message}")]
    Format {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl Calibration {
    /// The threshold classifier alone, from aligned distances and labels.
    pub fn from_distances(
        distances: &[f64],
        close: &[bool],
        t_d_m: f64,
        protocol: &str,
    ) -> Result<Calibration, CalibrationError> {
        let t = Threshold::train(distances, close)?;
        let errors = distances
            .iter()
            .zip(close)
            .filter(|(d, c)| t.close(**d) != **c)
            .count();
        Ok(Calibration {
            protocol: protocol.to_owned(),
            t_d_m,
            pairs: distances.len(),
            threshold: t.threshold as f32,
            threshold_train_error: Some(errors as f64 / distances.len() as f64),
            learned: None,
            learned_train_error: None,
        })
    }

    /// A given threshold alone, untrained (`--close`, tests).
    pub fn threshold_only(threshold: f32, t_d_m: f64, protocol: &str) -> Calibration {
        Calibration {
            protocol: protocol.to_owned(),
            t_d_m,
            pairs: 0,
            threshold,
            threshold_train_error: None,
            learned: None,
            learned_train_error: None,
        }
    }

    /// Both classifiers: the threshold from the distances, the learned one from the
    /// feature rows of the same pairs.
    pub fn train(
        distances: &[f64],
        rows: &[[f64; FEATURES]],
        close: &[bool],
        t_d_m: f64,
        protocol: &str,
    ) -> Result<Calibration, CalibrationError> {
        let mut c = Calibration::from_distances(distances, close, t_d_m, protocol)?;
        let model = Learned::train(rows, close)?;
        let errors = rows
            .iter()
            .zip(close)
            .filter(|(r, c)| model.close(r) != **c)
            .count();
        c.learned = Some(model);
        c.learned_train_error = Some(errors as f64 / rows.len() as f64);
        Ok(c)
    }

    /// Reads a calibration file.
    pub fn load(path: &Path) -> Result<Calibration, CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Calibration::parse(&text, path)
    }

    /// Parses a calibration's JSON (read from `path`, named in errors) and checks it.
    pub fn parse(text: &str, path: &Path) -> Result<Calibration, CalibrationError> {
        let c: Calibration = serde_json::from_str(text).map_err(|e| CalibrationError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let ok = c.threshold.is_finite()
            && c.threshold > 0.0
            && c.t_d_m.is_finite()
            && c.t_d_m > 0.0
            && c.learned.as_ref().is_none_or(|m| {
                m.mean.len() == FEATURES
                    && m.scale.len() == FEATURES
                    && m.weights.len() == 1 + FEATURES + FEATURES * (FEATURES + 1) / 2
                    && m.weights
                        .iter()
                        .chain(&m.mean)
                        .chain(&m.scale)
                        .all(|x| x.is_finite())
            });
        if !ok {
            return Err(CalibrationError::Format {
                path: path.to_path_buf(),
                message: "a threshold, t_d or model out of range".to_owned(),
            });
        }
        Ok(c)
    }

    /// Writes the calibration (whole or not at all).
    pub fn save(&self, path: &Path) -> Result<(), CalibrationError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| CalibrationError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        vg_interfaces::codec::write_atomic(path, text.as_bytes()).map_err(|e| {
            CalibrationError::Io {
                path: path.to_path_buf(),
                source: std::io::Error::other(e.to_string()),
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_saved_calibration_reads_back_and_a_damaged_one_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("calibration.json");
        let c = Calibration::from_distances(
            &[1.0, 2.0, 5.0, 6.0],
            &[true, true, false, false],
            0.14,
            "t",
        )
        .expect("calibration");
        c.save(&path).expect("save");
        assert_eq!(Calibration::load(&path).expect("load"), c);
        let given = Calibration::threshold_only(4.8, 0.07, "--close");
        given.save(&path).expect("save");
        assert_eq!(Calibration::load(&path).expect("load"), given);
        std::fs::write(&path, "{\"threshold\": 1}").expect("write");
        assert!(matches!(
            Calibration::load(&path),
            Err(CalibrationError::Format { .. })
        ));
        let mut bad = c.clone();
        bad.t_d_m = -1.0;
        bad.save(&path).expect("save");
        assert!(Calibration::load(&path).is_err());
    }
}
