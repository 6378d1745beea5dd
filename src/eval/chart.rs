//! `metrics.png`: a grouped bar chart of the main metrics, one group per
//! metric, one bar per (rollout set, split), drawn with a built-in 5x7
//! bitmap font so no font files are needed.

use image::{Rgb, RgbImage};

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

/// 5x7 glyphs, one row a byte (low 5 bits, MSB left).
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        '-' | '_' => [0, 0, 0, 31, 0, 0, 0],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '/' => [0, 1, 2, 4, 8, 16, 0],
        _ => [0; 7],
    }
}

fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, scale: i64, color: [u8; 3]) {
    for (i, c) in s.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (16 >> col) != 0 {
                    rect(
                        img,
                        x + (i as i64 * 6 + col) * scale,
                        y + row as i64 * scale,
                        scale,
                        scale,
                        color,
                    );
                }
            }
        }
    }
}

fn rect(img: &mut RgbImage, x: i64, y: i64, w: i64, h: i64, color: [u8; 3]) {
    for yy in y.max(0)..(y + h).min(H as i64) {
        for xx in x.max(0)..(x + w).min(W as i64) {
            img.put_pixel(xx as u32, yy as u32, Rgb(color));
        }
    }
}

/// The chart as PNG bytes (deterministic for the same metrics).
pub fn metrics_png(sets: &[(String, SetAcc)]) -> Vec<u8> {
    let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
    let (left, top, bottom) = (50i64, 40i64, 400i64);
    let plot_h = bottom - top;
    text(
        &mut img,
        left,
        12,
        "ALFRED-PREP EVALUATION (%)",
        2,
        [0, 0, 0],
    );
    // Axis and grid lines every 20%.
    for k in 0..=5 {
        let y = bottom - plot_h * k / 5;
        rect(&mut img, left, y, W as i64 - left - 10, 1, [220, 220, 220]);
        text(&mut img, 10, y - 3, &format!("{}", k * 20), 1, [90, 90, 90]);
    }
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
                None => text(&mut img, x, bottom - 10, "-", 1, [150, 150, 150]),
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
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(img.as_raw(), W, H, image::ExtendedColorType::Rgb8)
        .expect("PNG encodes to memory");
    out
}

use image::ImageEncoder;
