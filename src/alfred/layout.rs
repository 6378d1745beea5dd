//! ALFRED scene layouts (`gen/layouts/FloorPlan<N>-layout.npy`): the
//! reachable grid positions of a floor plan.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use crate::geometry::to_grid;

/// A problem with a layout file.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{path}: {message}")]
pub struct LayoutError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong.
    pub message: String,
}

/// Parses a NumPy `.npy` file holding a little-endian float64 (n, 2) array
/// (the only kind ALFRED's layouts use) into (x, z) pairs.
pub fn parse_npy_xz(bytes: &[u8]) -> Result<Vec<(f64, f64)>, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (bad magic)".into());
    }
    let (header_len, start): (usize, usize) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let header = start
        .checked_add(header_len)
        .and_then(|end| bytes.get(start..end))
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or("truncated .npy header")?;
    let compact: String = header.chars().filter(|c| !c.is_whitespace()).collect();
    if !compact.contains("'descr':'<f8'") {
        return Err(format!(
            "expected little-endian float64 ('<f8'), header is {header:?}"
        ));
    }
    if !compact.contains("'fortran_order':False") {
        return Err("Fortran-ordered arrays are not supported".into());
    }
    let shape = compact
        .split("'shape':(")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .ok_or("no shape in .npy header")?;
    let dims: Vec<usize> = shape
        .split(',')
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("bad shape ({shape})"))
        })
        .collect::<Result<_, _>>()?;
    let n = match dims.as_slice() {
        [n, 2] => *n,
        [0] => 0,
        _ => return Err(format!("expected shape (n, 2), found ({shape})")),
    };
    let data = &bytes[start + header_len..];
    // The shape comes from the file: its byte count is checked arithmetic.
    let need = n
        .checked_mul(16)
        .ok_or_else(|| format!("shape ({shape}) is too large"))?;
    if data.len() < need {
        return Err(format!(
            "truncated data: {n} rows need {need} bytes, found {}",
            data.len()
        ));
    }
    let f = |i: usize| f64::from_le_bytes(data[i * 8..i * 8 + 8].try_into().expect("8 bytes"));
    Ok((0..n).map(|i| (f(2 * i), f(2 * i + 1))).collect())
}

/// The reachable grid cells of one floor plan, from `layout.npy`.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Reachable cells `(round(x / 0.25), round(z / 0.25))`.
    pub cells: HashSet<(i32, i32)>,
    /// Bounding box of the cells: (min gx, min gz, max gx, max gz).
    pub bbox: (i32, i32, i32, i32),
}

/// Why a list of points is no layout.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PointsError {
    /// No point at all.
    #[error("layout has no reachable positions")]
    Empty,
    /// A point off the map.
    #[error("position ({x}, {z}) is not a finite coordinate within 100 m")]
    OffMap {
        /// Metres.
        x: f64,
        /// Metres.
        z: f64,
    },
}

impl Layout {
    /// Builds a layout from metric (x, z) points.
    pub fn from_points(points: &[(f64, f64)]) -> Result<Layout, PointsError> {
        if points.is_empty() {
            return Err(PointsError::Empty);
        }
        let mut cells = HashSet::with_capacity(points.len());
        for &(x, z) in points {
            if !x.is_finite() || !z.is_finite() || x.abs() > 100.0 || z.abs() > 100.0 {
                return Err(PointsError::OffMap { x, z });
            }
            cells.insert((to_grid(x), to_grid(z)));
        }
        let bbox = cells
            .iter()
            .fold((i32::MAX, i32::MAX, i32::MIN, i32::MIN), |b, &(x, z)| {
                (b.0.min(x), b.1.min(z), b.2.max(x), b.3.max(z))
            });
        Ok(Layout { cells, bbox })
    }

    /// Loads `<dir>/<floor_plan>-layout.npy`.
    pub fn load(dir: &Path, floor_plan: &str, cap: u64) -> Result<Layout, LayoutError> {
        let path = dir.join(format!(
            "{}-layout.npy",
            crate::io::sanitize_file_name(floor_plan)
        ));
        let err = |message: String| LayoutError {
            path: path.clone(),
            message,
        };
        let points = crate::alfred::source::with_file_bytes(&path, cap, parse_npy_xz)
            .map_err(|e| err(e.to_string()))?
            .map_err(err)?;
        Layout::from_points(&points).map_err(|e| err(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(points: &[(f64, f64)]) -> Vec<u8> {
        let mut header = format!(
            "{{'descr': '<f8', 'fortran_order': False, 'shape': ({}, 2), }}",
            points.len()
        );
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        for (x, z) in points {
            out.extend_from_slice(&x.to_le_bytes());
            out.extend_from_slice(&z.to_le_bytes());
        }
        out
    }

    #[test]
    fn parses_npy_and_builds_cells() {
        let pts = [(-0.25, 1.5), (0.0, 1.5), (0.25, 1.75)];
        assert_eq!(parse_npy_xz(&npy(&pts)).unwrap(), pts);
        let l = Layout::from_points(&pts).unwrap();
        assert!(l.cells.contains(&(-1, 6)) && l.cells.contains(&(1, 7)));
        assert_eq!(l.bbox, (-1, 6, 1, 7));
        let mut bad = npy(&pts);
        bad.truncate(bad.len() - 4);
        assert!(parse_npy_xz(&bad).unwrap_err().contains("truncated"));
        assert!(parse_npy_xz(b"hello world").is_err());
        // A shape whose byte count overflows usize is an error, not a panic.
        let huge = format!(
            "{{'descr': '<f8', 'fortran_order': False, 'shape': ({}, 2), }}",
            usize::MAX / 4
        );
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(huge.len() as u16).to_le_bytes());
        b.extend_from_slice(huge.as_bytes());
        assert!(parse_npy_xz(&b).unwrap_err().contains("too large"));
    }

    #[test]
    fn loads_the_fixture_layouts() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/layouts");
        let l = Layout::load(&dir, "FloorPlan8", 1 << 20).unwrap();
        assert_eq!(l.cells.len(), 172);
        assert!(Layout::load(&dir, "FloorPlan8", 100)
            .unwrap_err()
            .to_string()
            .contains("cap"));
        assert!(Layout::load(&dir, "FloorPlan999", 1 << 20)
            .unwrap_err()
            .to_string()
            .contains("FloorPlan999-layout.npy"));
    }
}
