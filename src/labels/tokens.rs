//! Spatial tokens (contract §4): a detected box in view p placed in
//! panoramic, agent-body coordinates.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, FixedSizeListArray, Float32Array, Int8Array, ListArray, StringArray,
    StructArray,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{Int16Type, Int32Type, Int8Type};

use crate::detect::Detection;
use crate::geometry::FOV_DEG;
use crate::io::shard::Shard;
use crate::io::IoError;

/// One spatial token.
#[derive(Debug, Clone, PartialEq)]
pub struct Token {
    /// THOR objectType.
    pub class: String,
    /// Panorama view 0..7.
    pub view: i8,
    /// Normalised box centre x in [0, 1].
    pub cx: f32,
    /// Normalised box centre y in [0, 1].
    pub cy: f32,
    /// Normalised box width.
    pub w: f32,
    /// Normalised box height.
    pub h: f32,
    /// Horizontal angle in the agent-body frame, degrees.
    pub theta_deg: f32,
    /// Vertical angle relative to the centre of the horizon range, degrees.
    pub phi_deg: f32,
    /// `[sin theta, cos theta, sin phi, w, h]`.
    pub vec: [f32; 5],
}

/// The token of a box in view `view` seen at camera horizon `horizon`.
/// A box with inclusive corners x1..x2 covers the span [x1, x2 + 1).
pub fn token(d: &Detection, view: u8, horizon: i32) -> Token {
    let (x1, y1, x2, y2) = (d.x1 as f64, d.y1 as f64, d.x2 as f64, d.y2 as f64);
    let cx = (x1 + x2 + 1.0) / 600.0;
    let cy = (y1 + y2 + 1.0) / 600.0;
    let w = (x2 - x1 + 1.0) / 300.0;
    let h = (y2 - y1 + 1.0) / 300.0;
    let t = (FOV_DEG / 2.0).to_radians().tan();
    let theta = (2.0 * (cx - 0.5) * t).atan().to_degrees() + 45.0 * view as f64;
    let delta = 15.0 - horizon as f64;
    let phi = (2.0 * (0.5 - cy) * t).atan().to_degrees() + delta;
    let (st, ct) = theta.to_radians().sin_cos();
    Token {
        class: d.class.clone(),
        view: view as i8,
        cx: cx as f32,
        cy: cy as f32,
        w: w as f32,
        h: h as f32,
        theta_deg: theta as f32,
        phi_deg: phi as f32,
        vec: [
            st as f32,
            ct as f32,
            phi.to_radians().sin() as f32,
            w as f32,
            h as f32,
        ],
    }
}

/// A detection as kept in memory for the join: the box, its view and the
/// camera horizon (12 bytes and a class index).
#[derive(Debug, Clone, Copy, PartialEq)]
struct CompactDet {
    class: u32,
    view: i8,
    horizon: i8,
    bbox: [i16; 4],
}

/// Every detection of one episode in a `panoramas` table, by step.
#[derive(Debug, Default)]
pub struct EpisodePanoramas {
    classes: Vec<String>,
    by_step: HashMap<i32, Vec<CompactDet>>,
}

impl EpisodePanoramas {
    /// The tokens of step `t`, in view order then detection order, or
    /// `None` when the table has no panorama for it.
    pub fn tokens(&self, t: i32) -> Option<Vec<Token>> {
        let dets = self.by_step.get(&t)?;
        Some(
            dets.iter()
                .map(|d| {
                    let det = Detection {
                        object_id: String::new(),
                        class: self.classes[d.class as usize].clone(),
                        x1: d.bbox[0],
                        y1: d.bbox[1],
                        x2: d.bbox[2],
                        y2: d.bbox[3],
                        pixels: 0,
                        score: 1.0,
                    };
                    token(&det, d.view as u8, d.horizon as i32)
                })
                .collect(),
        )
    }
}

/// Where one episode's rows lie: a run of consecutive rows of one file.
#[derive(Debug, Clone, Copy)]
struct Span {
    file: u32,
    start: u64,
    rows: u64,
}

/// The open reader: a file read from row `next` on, with the rows of the
/// current batch from `offset` on not yet consumed.
struct Cursor {
    file: usize,
    reader: parquet::arrow::arrow_reader::ParquetRecordBatchReader,
    batch: Option<arrow::array::RecordBatch>,
    offset: usize,
    /// File row of `batch`'s row `offset` (of the reader's next batch when
    /// `batch` is `None`).
    next: u64,
}

impl Cursor {
    /// Reads the next batch once the current one is used up; returns how
    /// many of its rows are not consumed yet.
    fn fill(&mut self, path: &Path) -> Result<usize, IoError> {
        if self.batch.is_none() {
            self.batch = match self.reader.next() {
                Some(b) => Some(b.map_err(|e| IoError::parquet(path, e.into()))?),
                None => return Err(not_panoramas(path, "fewer rows than its task_id column")),
            };
            self.offset = 0;
        }
        Ok(self.batch.as_ref().expect("a batch").num_rows() - self.offset)
    }

    /// Consumes `n` rows of the current batch.
    fn consume(&mut self, n: usize) {
        self.offset += n;
        self.next += n as u64;
        if self
            .batch
            .as_ref()
            .is_some_and(|b| self.offset == b.num_rows())
        {
            self.batch = None;
        }
    }
}

/// A `panoramas` folder read as a stream for a merge join: `labels`
/// asks for episodes in path order, the table holds them in path order,
/// so a cursor walks the files once and memory holds one episode's
/// detections, one decoded batch and, per episode of the table, where its
/// rows start (about 60 bytes an episode, never a view). An episode asked
/// for out of order (another order of the same episodes) still reads: the
/// cursor reopens at that episode's row group.
pub struct PanoramaTable {
    files: Vec<std::path::PathBuf>,
    metas: Vec<parquet::arrow::arrow_reader::ArrowReaderMetadata>,
    /// Leaf columns read: task_id, t, view, horizon and the detections'
    /// class and box.
    masks: Vec<parquet::arrow::ProjectionMask>,
    episodes: HashMap<String, Span>,
    cursor: Option<Cursor>,
}

fn not_panoramas(path: &Path, what: &str) -> IoError {
    IoError::Other {
        path: path.into(),
        message: format!(
            "not a panoramas table ({what}): --panoramas takes the folder `alfred-prep \
             panoramas` writes, usually OUT/panoramas"
        ),
    }
}

/// Decoded rows per batch while streaming.
const BATCH_ROWS: usize = 4096;

impl PanoramaTable {
    /// Opens every shard of `dir` (the `OUT/panoramas` folder).
    pub fn open(dir: &Path) -> Result<PanoramaTable, IoError> {
        Self::open_shard(dir, None)
    }

    /// Opens `dir`; with a shard, only that shard's files when there are
    /// any (the other shards' files may be replaced while this one reads).
    /// Reads the `task_id` column once to find where each episode's rows
    /// are.
    pub fn open_shard(dir: &Path, shard: Option<Shard>) -> Result<PanoramaTable, IoError> {
        use parquet::arrow::arrow_reader::{
            ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
        };
        use parquet::arrow::ProjectionMask;
        let mut files: Vec<_> = std::fs::read_dir(dir)
            .map_err(|e| IoError::file(dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
            .collect();
        files.sort();
        if let Some(sh) = shard {
            let mine = |p: &std::path::PathBuf| {
                p.file_name()
                    .and_then(|n| Shard::of_file_name(&n.to_string_lossy()))
                    == Some(sh)
            };
            if files.iter().any(mine) {
                files.retain(mine);
            }
        }
        if files.is_empty() {
            return Err(IoError::Other {
                path: dir.into(),
                message: "no .parquet files: --panoramas takes the folder `alfred-prep \
                          panoramas` writes, usually OUT/panoramas"
                    .into(),
            });
        }
        let mut table = PanoramaTable {
            files: Vec::new(),
            metas: Vec::new(),
            masks: Vec::new(),
            episodes: HashMap::new(),
            cursor: None,
        };
        for (fi, path) in files.iter().enumerate() {
            let f = std::fs::File::open(path).map_err(|e| IoError::file(path, e))?;
            let meta = ArrowReaderMetadata::load(&f, ArrowReaderOptions::new())
                .map_err(|e| IoError::parquet(path, e))?;
            let descr = meta.metadata().file_metadata().schema_descr_ptr();
            let leaf = |want: &[&str]| {
                descr
                    .columns()
                    .iter()
                    .position(|c| {
                        let parts = c.path().parts();
                        parts.first().map(String::as_str) == Some(want[0])
                            && parts.last().map(String::as_str) == Some(want[1])
                    })
                    .ok_or_else(|| {
                        if want[0] == "detections" {
                            IoError::Other {
                                path: path.clone(),
                                message: "detections lack class or box columns".into(),
                            }
                        } else {
                            not_panoramas(path, &format!("no column {}", want[0]))
                        }
                    })
            };
            let task = leaf(&["task_id", "task_id"])?;
            let mut leaves = vec![task];
            for n in ["t", "view", "horizon"] {
                leaves.push(leaf(&[n, n])?);
            }
            if descr
                .columns()
                .iter()
                .all(|c| c.path().parts()[0] != "detections")
            {
                return Err(not_panoramas(path, "no column detections"));
            }
            for n in ["class", "x1", "y1", "x2", "y2"] {
                leaves.push(leaf(&["detections", n])?);
            }
            // Where each episode's rows are: the task_id column alone.
            let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(
                f.try_clone().map_err(|e| IoError::file(path, e))?,
                meta.clone(),
            )
            .with_projection(ProjectionMask::leaves(&descr, [task]))
            .with_batch_size(8192)
            .build()
            .map_err(|e| IoError::parquet(path, e))?;
            let mut row = 0u64;
            let mut last: Option<String> = None;
            for batch in reader {
                let batch = batch.map_err(|e| IoError::parquet(path, e.into()))?;
                let col = batch.column(0);
                let Some(ids) = col.as_string_opt::<i32>() else {
                    return Err(not_panoramas(path, "task_id is not a string column"));
                };
                for k in 0..ids.len() {
                    let id = ids.value(k);
                    if last.as_deref() == Some(id) {
                        table.episodes.get_mut(id).expect("an open span").rows += 1;
                    } else {
                        if table.episodes.contains_key(id) {
                            return Err(IoError::Other {
                                path: path.clone(),
                                message: format!(
                                    "the rows of episode {id} are not together (or the folder \
                                     holds it twice): not a panoramas table as `alfred-prep \
                                     panoramas` writes it"
                                ),
                            });
                        }
                        table.episodes.insert(
                            id.to_string(),
                            Span {
                                file: fi as u32,
                                start: row,
                                rows: 1,
                            },
                        );
                        last = Some(id.to_string());
                    }
                    row += 1;
                }
            }
            table.files.push(path.clone());
            table.metas.push(meta);
            table.masks.push(ProjectionMask::leaves(&descr, leaves));
        }
        Ok(table)
    }

    /// Whether the table has any panorama of this episode.
    pub fn has_episode(&self, task_id: &str) -> bool {
        self.episodes.contains_key(task_id)
    }

    /// Puts the cursor on row `row` of file `file`: reading on when it is
    /// at or before it in the same row group or the next, else reopening
    /// at `row`'s row group.
    fn seek(&mut self, file: usize, row: u64) -> Result<(), IoError> {
        use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
        let path = &self.files[file];
        let groups = self.metas[file].metadata().row_groups();
        let group_of = |r: u64| {
            let mut start = 0u64;
            for (g, rg) in groups.iter().enumerate() {
                let n = rg.num_rows() as u64;
                if r < start + n {
                    return (g, start);
                }
                start += n;
            }
            (groups.len(), start)
        };
        let reuse = self.cursor.as_ref().is_some_and(|c| {
            c.file == file && c.next <= row && group_of(row).0 <= group_of(c.next).0 + 1
        });
        if !reuse {
            let (g, start) = group_of(row);
            let f = std::fs::File::open(path).map_err(|e| IoError::file(path, e))?;
            let reader =
                ParquetRecordBatchReaderBuilder::new_with_metadata(f, self.metas[file].clone())
                    .with_projection(self.masks[file].clone())
                    .with_row_groups((g..groups.len()).collect())
                    .with_batch_size(BATCH_ROWS)
                    .build()
                    .map_err(|e| IoError::parquet(path, e))?;
            self.cursor = Some(Cursor {
                file,
                reader,
                batch: None,
                offset: 0,
                next: start,
            });
        }
        let c = self.cursor.as_mut().expect("an open cursor");
        while c.next < row {
            let left = c.fill(path)?;
            c.consume(left.min((row - c.next) as usize));
        }
        Ok(())
    }

    /// One episode's detections, or `None` when the table has no view of
    /// it. Cheapest when asked in the table's own order.
    pub fn episode(&mut self, task_id: &str) -> Result<Option<EpisodePanoramas>, IoError> {
        let Some(span) = self.episodes.get(task_id).copied() else {
            return Ok(None);
        };
        let file = span.file as usize;
        self.seek(file, span.start)?;
        let path = self.files[file].clone();
        let c = self.cursor.as_mut().expect("an open cursor");
        let mut ep = EpisodePanoramas::default();
        let mut class_ids: HashMap<String, u32> = HashMap::new();
        let mut left = span.rows;
        while left > 0 {
            let n = c.fill(&path)?.min(left as usize);
            let batch = c.batch.as_ref().expect("a batch");
            let bad = |what: &str| not_panoramas(&path, what);
            let col = |n: &str| {
                batch
                    .column_by_name(n)
                    .ok_or_else(|| bad(&format!("no column {n}")))
            };
            let t = col("t")?
                .as_primitive_opt::<Int32Type>()
                .ok_or_else(|| bad("t is not int32"))?;
            let view = col("view")?
                .as_primitive_opt::<Int8Type>()
                .ok_or_else(|| bad("view is not int8"))?;
            let hor = col("horizon")?
                .as_primitive_opt::<Int32Type>()
                .ok_or_else(|| bad("horizon is not int32"))?;
            let dets = col("detections")?
                .as_list_opt::<i32>()
                .ok_or_else(|| bad("detections is not a list"))?;
            let items = dets
                .values()
                .as_struct_opt()
                .ok_or_else(|| bad("detections"))?;
            let field = |n: &str| items.column_by_name(n);
            let lacks = || IoError::Other {
                path: path.clone(),
                message: "detections lack class or box columns".into(),
            };
            let cls = field("class")
                .and_then(|c| c.as_string_opt::<i32>())
                .ok_or_else(lacks)?;
            let mut bx = Vec::with_capacity(4);
            for n in ["x1", "y1", "x2", "y2"] {
                bx.push(
                    field(n)
                        .and_then(|c| c.as_primitive_opt::<Int16Type>())
                        .ok_or_else(lacks)?,
                );
            }
            let offsets = dets.value_offsets();
            for row in c.offset..c.offset + n {
                let entry = ep.by_step.entry(t.value(row)).or_default();
                for k in offsets[row] as usize..offsets[row + 1] as usize {
                    let name = cls.value(k);
                    let class = match class_ids.get(name) {
                        Some(&c) => c,
                        None => {
                            let c = ep.classes.len() as u32;
                            ep.classes.push(name.to_string());
                            class_ids.insert(name.to_string(), c);
                            c
                        }
                    };
                    entry.push(CompactDet {
                        class,
                        view: view.value(row),
                        horizon: hor.value(row) as i8,
                        bbox: [
                            bx[0].value(k),
                            bx[1].value(k),
                            bx[2].value(k),
                            bx[3].value(k),
                        ],
                    });
                }
            }
            c.consume(n);
            left -= n as u64;
        }
        Ok(Some(ep))
    }
}

/// The `tokens` column from one token list per row.
pub fn tokens_column(rows: &[Vec<Token>]) -> ArrayRef {
    let all: Vec<&Token> = rows.iter().flatten().collect();
    let f = |get: fn(&Token) -> f32| {
        Arc::new(Float32Array::from_iter_values(all.iter().map(|t| get(t)))) as ArrayRef
    };
    let vecs = vec_array(all.iter().copied());
    let children: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(
            all.iter().map(|t| t.class.as_str()),
        )),
        Arc::new(Int8Array::from_iter_values(all.iter().map(|t| t.view))),
        f(|t| t.cx),
        f(|t| t.cy),
        f(|t| t.w),
        f(|t| t.h),
        f(|t| t.theta_deg),
        f(|t| t.phi_deg),
        Arc::new(vecs),
    ];
    let structs = StructArray::new(crate::schema::token_fields(), children, None);
    Arc::new(ListArray::new(
        crate::schema::token_item(),
        OffsetBuffer::from_lengths(rows.iter().map(Vec::len)),
        Arc::new(structs),
        None,
    ))
}

/// The tokens' 5-vectors as one fixed-size-list array.
fn vec_array<'a>(tokens: impl Iterator<Item = &'a Token>) -> FixedSizeListArray {
    let item = Arc::new(arrow::datatypes::Field::new(
        "item",
        arrow::datatypes::DataType::Float32,
        false,
    ));
    let values = Float32Array::from_iter_values(tokens.flat_map(|t| t.vec));
    FixedSizeListArray::new(item, 5, Arc::new(values), None)
}

/// The tensor-friendly twins of [`tokens_column`]: `token_vec`
/// (list of 5-vectors), `token_class_id` (list of vocabulary ids) and
/// `token_view` (list of view indices), in [`crate::schema::token_tensor_fields`]'s order.
pub fn token_tensor_columns<'a>(rows: impl Iterator<Item = &'a [Token]> + Clone) -> Vec<ArrayRef> {
    let fields = crate::schema::token_tensor_fields();
    let item = |i: usize| match fields[i].data_type() {
        arrow::datatypes::DataType::List(f) => f.clone(),
        _ => unreachable!("token tensor columns are lists"),
    };
    let offsets = || OffsetBuffer::from_lengths(rows.clone().map(<[Token]>::len));
    let all = || rows.clone().flatten();
    let vecs = vec_array(all());
    let vocab = crate::scene::classes::vocabulary();
    let ids = arrow::array::Int16Array::from_iter_values(all().map(|t| vocab.id(&t.class)));
    let views = Int8Array::from_iter_values(all().map(|t| t.view));
    vec![
        Arc::new(ListArray::new(item(0), offsets(), Arc::new(vecs), None)),
        Arc::new(ListArray::new(item(1), offsets(), Arc::new(ids), None)),
        Arc::new(ListArray::new(item(2), offsets(), Arc::new(views), None)),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x1: i16, y1: i16, x2: i16, y2: i16) -> Detection {
        Detection {
            object_id: "Mug|+00.00|+00.00|+00.00".into(),
            class: "Mug".into(),
            x1,
            y1,
            x2,
            y2,
            pixels: 100,
            score: 1.0,
        }
    }

    #[test]
    fn centred_box_in_view_two_is_ninety_degrees_right() {
        // Pixels 140..159 span [140, 160): centre exactly 150 -> cx = 0.5.
        let t = token(&det(140, 140, 159, 159), 2, 15);
        assert_eq!(t.cx, 0.5);
        assert!((t.theta_deg - 90.0).abs() < 1e-5);
        assert!(t.phi_deg.abs() < 1e-5);
        assert!((t.vec[0] - 1.0).abs() < 1e-6 && t.vec[1].abs() < 1e-6);
        assert!((t.w - 20.0 / 300.0).abs() < 1e-7);
    }

    #[test]
    fn edges_of_the_view_are_thirty_degrees_off() {
        // A box covering the whole right half: cx = 0.75 -> atan(0.5 tan 30).
        let t = token(&det(150, 0, 299, 299), 0, 30);
        let expect = (0.5 * 30f64.to_radians().tan()).atan().to_degrees();
        assert!((t.theta_deg as f64 - expect).abs() < 1e-4);
        // Looking down 30: delta = -15, a centred box is 15 degrees below.
        assert!((t.phi_deg + 15.0).abs() < 1e-5);
        assert!((t.vec[2] as f64 - (-15f64).to_radians().sin()).abs() < 1e-6);
        // The whole image: theta = 0 at view 0, w = h = 1.
        let all = token(&det(0, 0, 299, 299), 0, 15);
        assert_eq!((all.cx, all.w, all.h), (0.5, 1.0, 1.0));
    }
}
