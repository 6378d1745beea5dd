//! The oracle detector: one box per visible object instance with at least
//! ALFRED's MIN_VISIBLE_PIXELS, read off the instance buffer.

use super::{Detection, Detector};
use crate::render::{Frame, SIZE};
use crate::scene::{Kind, Scene};

/// ALFRED's MIN_VISIBLE_PIXELS.
pub const MIN_VISIBLE_PIXELS: i32 = 10;

/// The oracle.
#[derive(Debug, Clone, Copy, Default)]
pub struct OracleDetector;

impl Detector for OracleDetector {
    fn name(&self) -> &'static str {
        "oracle"
    }

    fn detect(&self, scene: &Scene, frame: &Frame) -> Vec<Detection> {
        // (x1, y1, x2, y2, pixels) per instance.
        let mut acc: Vec<(usize, usize, usize, usize, i32)> =
            vec![(usize::MAX, usize::MAX, 0, 0, 0); scene.objects.len() + 1];
        // Runs of one instance along each row update the box once.
        for (y, row) in frame.instance.chunks_exact(SIZE).enumerate() {
            let mut x = 0;
            while x < SIZE {
                let id = row[x];
                let start = x;
                // Eight pixels a step: the first unequal one ends the run.
                // (The step while all eight are equal is a constant, so the
                // next load need not wait for this one's compare.)
                while x + 8 <= SIZE {
                    let same = equal8(&row[x..x + 8], id);
                    if same == 0xff {
                        x += 8;
                    } else {
                        x += (!same).trailing_zeros() as usize;
                        break;
                    }
                }
                while x < SIZE && row[x] == id {
                    x += 1;
                }
                if id == 0 {
                    continue;
                }
                let a = &mut acc[id as usize];
                a.0 = a.0.min(start);
                a.1 = a.1.min(y);
                a.2 = a.2.max(x - 1);
                a.3 = a.3.max(y);
                a.4 += (x - start) as i32;
            }
        }
        acc.iter()
            .enumerate()
            .skip(1)
            .filter(|(k, a)| a.4 >= MIN_VISIBLE_PIXELS && scene.objects[k - 1].kind == Kind::Object)
            .map(|(k, a)| {
                let o = &scene.objects[k - 1];
                Detection {
                    object_id: o.id.clone(),
                    class: o.class.clone(),
                    x1: a.0 as i16,
                    y1: a.1 as i16,
                    x2: a.2 as i16,
                    y2: a.3 as i16,
                    pixels: a.4,
                    score: 1.0,
                }
            })
            .collect()
    }
}

/// A bit per value of `v` (eight of them) equal to `id`, the first value's
/// the lowest: two vector compares and masks.
#[inline(always)]
fn equal8(v: &[u32], id: u32) -> u32 {
    let v: &[u32; 8] = v.try_into().expect("eight values");
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY: SSE2 is part of x86-64; the loads read the eight values
        // of `v` (unaligned).
        unsafe {
            let ids = _mm_set1_epi32(id as i32);
            let lo = _mm_loadu_si128(v.as_ptr().cast());
            let hi = _mm_loadu_si128(v[4..].as_ptr().cast());
            let lo = _mm_movemask_ps(_mm_castsi128_ps(_mm_cmpeq_epi32(lo, ids)));
            let hi = _mm_movemask_ps(_mm_castsi128_ps(_mm_cmpeq_epi32(hi, ids)));
            (lo | hi << 4) as u32
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    v.iter()
        .enumerate()
        .fold(0, |m, (i, &x)| m | (u32::from(x == id) << i))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::SceneObject;

    /// Runs of every length from 1 to 19 (so across the eight-pixel steps
    /// and the row ends), against a count pixel by pixel.
    #[test]
    fn boxes_and_counts_match_a_pixel_by_pixel_count() {
        // Instances 1-6 objects, 7 a wall, 8 an object of two pixels.
        let objects: Vec<SceneObject> = (0..8)
            .map(|k| SceneObject {
                id: format!("Mug|+00.00|+00.00|+0{k}.00"),
                class: "Mug".into(),
                center: [0.0; 3],
                half: [0.1; 3],
                yaw_deg: 0.0,
                kind: if k == 6 {
                    Kind::Structure
                } else {
                    Kind::Object
                },
                container: None,
                hidden: false,
                asset: None,
            })
            .collect();
        let scene = Scene {
            objects,
            atlas: None,
        };
        let mut frame = Frame::empty(false);
        let (mut i, mut len, mut id) = (0, 1, 0u32);
        while i < frame.instance.len() {
            let end = (i + len).min(frame.instance.len());
            frame.instance[i..end].fill(id);
            i = end;
            len = len % 19 + 1;
            id = (id * 5 + 3) % 8;
        }
        frame.instance[SIZE * 7 + 3] = 8;
        frame.instance[SIZE * 200 + 299] = 8;
        let mut want = vec![(usize::MAX, usize::MAX, 0, 0, 0); 9];
        for (i, &v) in frame.instance.iter().enumerate() {
            let (x, y) = (i % SIZE, i / SIZE);
            let a = &mut want[v as usize];
            *a = (a.0.min(x), a.1.min(y), a.2.max(x), a.3.max(y), a.4 + 1);
        }
        let got = OracleDetector.detect(&scene, &frame);
        assert!(want[7].4 >= MIN_VISIBLE_PIXELS && want[8].4 == 2);
        let expect: Vec<(String, i16, i16, i16, i16, i32)> = (1..=6)
            .map(|k| {
                let a = want[k];
                let id = scene.objects[k - 1].id.clone();
                (id, a.0 as i16, a.1 as i16, a.2 as i16, a.3 as i16, a.4)
            })
            .collect();
        let got: Vec<_> = got
            .into_iter()
            .map(|d| (d.object_id, d.x1, d.y1, d.x2, d.y2, d.pixels))
            .collect();
        assert_eq!(got, expect);
        assert_eq!(
            got.len(),
            6,
            "the wall and the two-pixel object are not detected"
        );
    }
}
