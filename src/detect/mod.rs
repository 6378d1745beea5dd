//! Detectors: the `Detector` trait and the oracle over the instance buffer.

pub mod oracle;

use crate::render::Frame;
use crate::scene::Scene;

/// One detected box.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// THOR object id.
    pub object_id: String,
    /// THOR objectType.
    pub class: String,
    /// Inclusive pixel corners.
    pub x1: i16,
    /// Top.
    pub y1: i16,
    /// Right (inclusive).
    pub x2: i16,
    /// Bottom (inclusive).
    pub y2: i16,
    /// Visible pixels.
    pub pixels: i32,
    /// Confidence.
    pub score: f32,
}

impl Detection {
    /// The box's inclusive pixel corners `[x1, y1, x2, y2]`.
    pub fn corners(&self) -> [i32; 4] {
        [
            self.x1 as i32,
            self.y1 as i32,
            self.x2 as i32,
            self.y2 as i32,
        ]
    }
}

/// The detectors a stage config can name (plain data: the live detector is
/// built by [`DetectorKind::build`] inside the stage's run).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DetectorKind {
    /// The renderer's own boxes ([`oracle::OracleDetector`]).
    Oracle,
}

impl DetectorKind {
    /// The detector.
    pub fn build(self) -> Box<dyn Detector> {
        match self {
            DetectorKind::Oracle => Box::new(oracle::OracleDetector),
        }
    }
}

/// Something that finds objects in a frame.
pub trait Detector: Sync {
    /// The detector's name (recorded in the manifest).
    fn name(&self) -> &'static str;
    /// Detections in a deterministic order.
    fn detect(&self, scene: &Scene, frame: &Frame) -> Vec<Detection>;
}
