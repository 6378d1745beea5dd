//! Box sizes per object class for the proxy renderer, fitted from ALFRED's
//! own interaction boxes (`alfred-prep calibrate`) and shipped as a
//! versioned table (`src/render/sizes.json`).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The committed table.
pub const DEFAULT_TABLE: &str = include_str!("sizes.json");

/// Metric box sizes `[width x, height y, depth z]` per THOR objectType.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SizeTable {
    /// Table format and fit version.
    pub version: u32,
    /// How the table was made.
    pub source: String,
    /// Size of classes not in the table.
    pub default: [f64; 3],
    /// Per class: `[w, h, d]` in metres.
    pub classes: BTreeMap<String, [f64; 3]>,
    /// Per class: height of the box centre above the position in the
    /// object id (THOR positions are pivots, often at the bottom).
    #[serde(default)]
    pub offsets: BTreeMap<String, f64>,
}

impl SizeTable {
    /// The committed table.
    pub fn embedded() -> SizeTable {
        serde_json::from_str(DEFAULT_TABLE).expect("src/render/sizes.json is a valid size table")
    }

    /// The size of a class.
    pub fn size(&self, class: &str) -> [f64; 3] {
        self.classes.get(class).copied().unwrap_or(self.default)
    }

    /// The box centre's height above the id position.
    pub fn offset(&self, class: &str) -> f64 {
        self.offsets.get(class).copied().unwrap_or(0.0)
    }
}

/// The median of a non-empty list.
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}
