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
                // Eight pixels a step while the run lasts (a branch-free
                // compare the compiler turns into vector instructions).
                while x + 8 <= SIZE && row[x..x + 8].iter().fold(true, |all, &v| all & (v == id)) {
                    x += 8;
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
