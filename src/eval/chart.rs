//! `metrics.png`: a grouped bar chart of the main metrics, one group per
//! metric, one bar per (rollout set, split), drawn with a built-in 5x7
//! bitmap font so no font files are needed.

use image::{Rgb, RgbImage};

use crate::io::draw::{rect, text};

use super::report::SetAcc;

const W: u32 = 960;
const H: u32 = 480;
const METRICS: [(&str, &str); 6] = [
    ("action_f1", "ACTION F1"),
    ("nav_sr", "NAV SR"),
    ("nav_plw_sr", "NAV PLW"),
    ("sr", "SR"),
    ("gc", "GC"),
    ("plw_sr", "PLW SR"),
];
const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [174, 199, 232],
    [255, 127, 14],
    [255, 187, 120],
    [44, 160, 44],
    [152, 223, 138],
    [214, 39, 40],
    [255, 152, 150],
];

/// The plot area of both charts: its left edge, top and bottom (pixels).
const LEFT: i64 = 50;
const TOP: i64 = 40;
const BOTTOM: i64 = 400;

/// A white chart with its title and the 0-100% grid lines every 20%,
/// `grid_w` pixels wide.
fn canvas(title: &str, grid_w: i64) -> RgbImage {
    let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
    text(&mut img, LEFT, 12, title, 2, [0, 0, 0]);
    for k in 0..=5 {
        let y = BOTTOM - (BOTTOM - TOP) * k / 5;
        rect(&mut img, LEFT, y, grid_w, 1, [220, 220, 220]);
        text(&mut img, 10, y - 3, &format!("{}", k * 20), 1, [90, 90, 90]);
    }
    img
}

/// The chart as PNG bytes (deterministic for the same metrics).
pub fn metrics_png(sets: &[(String, SetAcc)]) -> Vec<u8> {
    let (left, top, bottom) = (LEFT, TOP, BOTTOM);
    let plot_h = bottom - top;
    let mut img = canvas("ALFRED-PREP EVALUATION (%)", W as i64 - left - 10);
    let bars: Vec<(String, &SetAcc, String)> = sets
        .iter()
        .flat_map(|(name, s)| {
            s.overall
                .keys()
                .map(move |split| (name.clone(), s, split.clone()))
        })
        .collect();
    let group_w = (W as i64 - left - 20) / METRICS.len() as i64;
    let bar_w = ((group_w - 16) / bars.len().max(1) as i64).max(2);
    for (m, (key, label)) in METRICS.iter().enumerate() {
        let gx = left + 8 + m as i64 * group_w;
        for (b, (_, s, split)) in bars.iter().enumerate() {
            let v = s.overall[split].metrics()[*key].as_f64();
            let x = gx + b as i64 * bar_w;
            match v {
                Some(v) => {
                    let h = (v.clamp(0.0, 1.0) * plot_h as f64).round() as i64;
                    rect(
                        &mut img,
                        x,
                        bottom - h,
                        bar_w - 2,
                        h.max(1),
                        PALETTE[b % PALETTE.len()],
                    );
                }
                None => text(&mut img, x, bottom - 10, "N/A", 1, [150, 150, 150]),
            }
        }
        text(&mut img, gx, bottom + 8, label, 1, [0, 0, 0]);
    }
    // Legend.
    for (b, (name, _, split)) in bars.iter().enumerate() {
        let x = left + (b as i64 % 3) * 300;
        let y = bottom + 26 + (b as i64 / 3) * 14;
        rect(&mut img, x, y, 10, 8, PALETTE[b % PALETTE.len()]);
        text(
            &mut img,
            x + 14,
            y,
            &format!("{name} {split}"),
            1,
            [0, 0, 0],
        );
    }
    // What the N/A groups need.
    let notes = super::report::missing_notes(sets);
    let short: Vec<&str> = notes
        .iter()
        .map(|n| {
            if n.starts_with("SR,") {
                "N/A SR / GC / PLW SR: NEED GOAL-MODE ROLLOUTS FROM A SIMULATOR (AI2-THOR)"
            } else if n.starts_with("Action F1") {
                "N/A ACTION F1: NEEDS TEACHER-FORCED ROLLOUTS"
            } else {
                "N/A NAV SR: NEEDS SUBGOAL-MODE ROLLOUTS"
            }
        })
        .collect();
    for (i, n) in short.iter().enumerate() {
        text(
            &mut img,
            left,
            H as i64 - 14 - 12 * (short.len() - 1 - i) as i64,
            n,
            1,
            [120, 120, 120],
        );
    }
    crate::io::draw::png_bytes(&img)
}

/// The angle noise of a set named like a `navigate` follower
/// (`follow-goal` is 0, `follow-goal:noise=30[,seed=S]` is 30).
pub fn follower_noise(name: &str) -> Option<f64> {
    let rest = name.strip_prefix("follow-goal")?;
    if rest.is_empty() {
        return Some(0.0);
    }
    let params = rest.strip_prefix(':')?;
    params
        .split(',')
        .find_map(|kv| kv.strip_prefix("noise="))
        .and_then(|v| v.parse().ok())
        .or(Some(0.0))
}

/// `nav_sr_vs_noise.png`: navigation SR and path-length-weighted SR of the
/// follower sets against their angle noise, one line each per split: how
/// good a localizer must be. `None` when fewer than two sets are followers.
pub fn noise_png(sets: &[(String, SetAcc)]) -> Option<Vec<u8>> {
    let mut points: Vec<(f64, &SetAcc)> = sets
        .iter()
        .filter_map(|(n, s)| Some((follower_noise(n)?, s)))
        .collect();
    if points.len() < 2 {
        return None;
    }
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
    let max_noise = points.last().map_or(1.0, |p| p.0).max(1.0);
    let (left, right, top, bottom) = (LEFT, W as i64 - 30, TOP, BOTTOM);
    let (plot_w, plot_h) = (right - left, bottom - top);
    let mut img = canvas(
        "NAV SR AND PLW-SR (%) OF FOLLOW-GOAL VS ITS ANGLE NOISE (DEGREES)",
        plot_w,
    );
    for (noise, _) in &points {
        let x = left + (noise / max_noise * plot_w as f64).round() as i64;
        text(
            &mut img,
            x - 6,
            bottom + 8,
            &format!("{noise:.0}"),
            1,
            [0, 0, 0],
        );
    }
    let mut splits: Vec<&String> = points.iter().flat_map(|(_, s)| s.overall.keys()).collect();
    splits.sort();
    splits.dedup();
    // Success (dark) and path-length-weighted success (light) per split.
    let lines = splits.iter().enumerate().flat_map(|(i, sp)| {
        [
            (2 * i, *sp, "nav_sr", "NAV SR"),
            (2 * i + 1, *sp, "nav_plw_sr", "NAV PLW-SR"),
        ]
    });
    for (i, (slot, split, key, label)) in lines.enumerate() {
        let color = PALETTE[slot % PALETTE.len()];
        let xy: Vec<(i64, i64)> = points
            .iter()
            .filter_map(|(noise, s)| {
                let v = s.overall.get(split)?.metrics()[key].as_f64()?;
                let x = left + (noise / max_noise * plot_w as f64).round() as i64;
                let y = bottom - (v.clamp(0.0, 1.0) * plot_h as f64).round() as i64;
                Some((x, y))
            })
            .collect();
        for w in xy.windows(2) {
            let ((x0, y0), (x1, y1)) = (w[0], w[1]);
            let n = (x1 - x0).abs().max((y1 - y0).abs()).max(1);
            for k in 0..=n {
                let x = x0 + (x1 - x0) * k / n;
                let y = y0 + (y1 - y0) * k / n;
                rect(&mut img, x - 1, y - 1, 3, 3, color);
            }
        }
        for (x, y) in &xy {
            rect(&mut img, x - 4, y - 4, 9, 9, color);
        }
        let (lx, ly) = (
            left + 300 * (i as i64 % 2),
            bottom + 26 + 14 * (i as i64 / 2),
        );
        rect(&mut img, lx, ly, 10, 8, color);
        text(
            &mut img,
            lx + 14,
            ly,
            &format!("{label} {split}"),
            1,
            [0, 0, 0],
        );
    }
    Some(crate::io::draw::png_bytes(&img))
}

#[cfg(test)]
mod noise_tests {
    use super::*;

    #[test]
    fn follower_names_give_their_noise() {
        assert_eq!(follower_noise("follow-goal"), Some(0.0));
        assert_eq!(follower_noise("follow-goal:noise=30"), Some(30.0));
        assert_eq!(follower_noise("follow-goal:noise=15,seed=2"), Some(15.0));
        assert_eq!(follower_noise("expert"), None);
        assert_eq!(follower_noise("follow-goalx"), None);
        assert!(noise_png(&[]).is_none());
    }
}
