//! A Parquet file written a batch at a time, its row groups closed at the
//! end of the first write after which the row group holds `rows` rows or
//! the writer's `memory_size` reaches `bytes`: the same bytes as an
//! `ArrowWriter` closing them by that rule, with one leaf column's writer
//! alive at a time.
//!
//! An `ArrowWriter` keeps a writer per leaf column (the page being filled,
//! the dictionary, the finished pages) for the whole row group: with token
//! lists, tens of megabytes, and more for larger episodes. Here each
//! write's leaf columns go to unnamed files ([`LeafSpill`]) as they come;
//! when the row group has its rows, the leaves are encoded one after the
//! other, each fed the writes' arrays exactly as an `ArrowWriter` would
//! feed it, its finished pages in a file too ([`SpillFactory`]). The
//! writer's `memory_size` after a write is the sum over its leaves, so
//! encoding the leaves one at a time, each noting its own after every
//! write, finds where an `ArrowWriter` would have closed the row group;
//! the leaves are encoded largest first, and a leaf stops at the first
//! write by which the leaves so far already reach `bytes` (the row group
//! ends there or earlier). A leaf encoded past the write the row group
//! ends at is encoded again up to it; the writes after it start the next
//! row group.
//!
//! A leaf of a nested column is fed as the column cut down to that leaf's
//! path (a list of structs of one field): its definition and repetition
//! levels are those of the whole column's leaf.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, FixedSizeListArray, LargeListArray, ListArray, RecordBatch,
    StructArray,
};
use arrow::datatypes::{DataType, Field, Fields, SchemaRef};
use parquet::arrow::arrow_writer::{
    compute_leaves, ArrowColumnChunk, ArrowColumnWriter, ArrowRowGroupWriterFactory,
};
use parquet::arrow::{add_encoded_arrow_schema_to_metadata, ArrowSchemaConverter};
use parquet::errors::{ParquetError, Result};
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;

use super::spill::{LeafSpill, SpillFactory};

/// When a row group closes: at the end of the first write after which it
/// holds `rows` rows or more, or the writer's `memory_size` is `bytes` or
/// more.
#[derive(Debug, Clone, Copy)]
pub struct RowGroupRule {
    /// Rows.
    pub rows: usize,
    /// The writer's `memory_size`, in bytes.
    pub bytes: usize,
}

/// See the module documentation.
pub struct ColumnarWriter<W: Write + Send> {
    file: SerializedFileWriter<W>,
    factory: ArrowRowGroupWriterFactory,
    schema: SchemaRef,
    dir: Arc<Path>,
    rule: RowGroupRule,
    /// Leaf columns of the schema.
    n_leaves: usize,
    /// The open row group's writes, per leaf (made at the first write).
    leaves: Vec<LeafSpill>,
    /// Rows of each of the open row group's writes.
    writes: Vec<usize>,
}

/// `array` of `field` cut down to each of its leaves in turn (depth
/// first, Parquet's leaf order), each with the field it is of.
pub fn leaf_paths(field: &Field, array: &ArrayRef) -> Result<Vec<(Field, ArrayRef)>> {
    let wrap = |dt: DataType| {
        Field::new(field.name(), dt, field.is_nullable()).with_metadata(field.metadata().clone())
    };
    let mut out = Vec::new();
    match field.data_type() {
        DataType::Struct(fields) => {
            let s = array.as_struct();
            for (child, column) in fields.iter().zip(s.columns()) {
                for (f, a) in leaf_paths(child, column)? {
                    let one =
                        StructArray::try_new(Fields::from(vec![f]), vec![a], s.nulls().cloned())?;
                    out.push((wrap(one.data_type().clone()), Arc::new(one) as ArrayRef));
                }
            }
        }
        DataType::List(item) => {
            let l = array.as_list::<i32>();
            for (f, a) in leaf_paths(item, l.values())? {
                let one =
                    ListArray::try_new(Arc::new(f), l.offsets().clone(), a, l.nulls().cloned())?;
                out.push((wrap(one.data_type().clone()), Arc::new(one) as ArrayRef));
            }
        }
        DataType::LargeList(item) => {
            let l = array.as_list::<i64>();
            for (f, a) in leaf_paths(item, l.values())? {
                let one = LargeListArray::try_new(
                    Arc::new(f),
                    l.offsets().clone(),
                    a,
                    l.nulls().cloned(),
                )?;
                out.push((wrap(one.data_type().clone()), Arc::new(one) as ArrayRef));
            }
        }
        DataType::FixedSizeList(item, size) => {
            let l = array.as_fixed_size_list();
            for (f, a) in leaf_paths(item, l.values())? {
                let one = FixedSizeListArray::try_new(Arc::new(f), *size, a, l.nulls().cloned())?;
                out.push((wrap(one.data_type().clone()), Arc::new(one) as ArrayRef));
            }
        }
        DataType::Map(..)
        | DataType::Union(..)
        | DataType::ListView(_)
        | DataType::LargeListView(_)
        | DataType::RunEndEncoded(..) => {
            return Err(ParquetError::General(format!(
                "column {}: {} is not written leaf by leaf",
                field.name(),
                field.data_type()
            )))
        }
        _ => out.push((field.clone(), Arc::clone(array))),
    }
    Ok(out)
}

/// Encodes `leaf`'s writes `0..=upto` (fewer if `mem` is given and the
/// leaves so far reach `bytes` first); adds its `memory_size` after each
/// write to `mem`. Returns its chunk and the last write it holds.
fn encode(
    leaf: &LeafSpill,
    mut writer: ArrowColumnWriter,
    upto: usize,
    mem: Option<(&mut [usize], usize)>,
) -> Result<(ArrowColumnChunk, usize)> {
    let mut last = upto;
    let mut mem = mem;
    for i in 0..=upto {
        write_leaf(&mut writer, leaf.field(), &leaf.get(i)?)?;
        if let Some((m, bytes)) = mem.as_mut() {
            m[i] += writer.memory_size();
            if m[i] >= *bytes {
                last = i;
                break;
            }
        }
    }
    Ok((writer.close()?, last))
}

fn write_leaf(writer: &mut ArrowColumnWriter, field: &Field, array: &ArrayRef) -> Result<()> {
    for leaf in compute_leaves(field, array)? {
        writer.write(&leaf)?;
    }
    Ok(())
}

impl<W: Write + Send> ColumnarWriter<W> {
    /// A writer of `schema` with `props` to `w`, as `ArrowWriter::try_new`
    /// would make it; the spill files go to `spill_dir` (which must exist).
    pub fn try_new(
        w: W,
        schema: SchemaRef,
        mut props: WriterProperties,
        spill_dir: &Path,
        rule: RowGroupRule,
    ) -> Result<Self> {
        let descr = ArrowSchemaConverter::new()
            .with_coerce_types(props.coerce_types())
            .convert(&schema)?;
        add_encoded_arrow_schema_to_metadata(&schema, &mut props);
        let file = SerializedFileWriter::new(w, descr.root_schema_ptr(), Arc::new(props))?;
        let dir: Arc<Path> = Arc::from(spill_dir);
        let factory = ArrowRowGroupWriterFactory::try_new(&file, Arc::clone(&schema))?
            .with_page_store_factory(SpillFactory::new(&dir));
        Ok(ColumnarWriter {
            file,
            factory,
            schema,
            dir,
            rule,
            n_leaves: descr.num_columns(),
            leaves: Vec::new(),
            writes: Vec::new(),
        })
    }

    /// Appends a batch's rows (one `ArrowWriter::write`).
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        if batch.num_rows() == 0 {
            return Ok(());
        }
        if batch.schema().fields() != self.schema.fields() {
            return Err(ParquetError::General(
                "the batch's schema is not the writer's".into(),
            ));
        }
        let mut i = 0;
        for (field, column) in self.schema.fields().iter().zip(batch.columns()) {
            for (f, a) in leaf_paths(field, column)? {
                if self.leaves.len() == i {
                    self.leaves.push(LeafSpill::new(&self.dir, Arc::new(f)));
                }
                self.leaves[i].push(a)?;
                i += 1;
            }
        }
        if i != self.n_leaves {
            return Err(ParquetError::General(format!(
                "{i} leaf columns cut from a batch of a schema with {}",
                self.n_leaves
            )));
        }
        self.writes.push(batch.num_rows());
        if self.writes.iter().sum::<usize>() >= self.rule.rows {
            self.close_groups(false)?;
        }
        Ok(())
    }

    /// Closes the row groups the rule closes among the writes held; with
    /// `at_end`, the last one too.
    fn close_groups(&mut self, at_end: bool) -> Result<()> {
        loop {
            let n = self.writes.len();
            let mut cum = Vec::with_capacity(n);
            let mut rows = 0;
            for r in &self.writes {
                rows += r;
                cum.push(rows);
            }
            let by_rows = cum.iter().position(|&r| r >= self.rule.rows);
            if n == 0 || (by_rows.is_none() && !at_end) {
                return Ok(());
            }
            let group = self.file.flushed_row_groups().len();
            let mut bound = by_rows.unwrap_or(n - 1);
            let mut mem = vec![0usize; n];
            let mut order: Vec<usize> = (0..self.leaves.len()).collect();
            order.sort_by_key(|&l| std::cmp::Reverse(self.leaves[l].bytes()));
            let mut writers: Vec<Option<ArrowColumnWriter>> = self
                .factory
                .create_column_writers(group)?
                .into_iter()
                .map(Some)
                .collect();
            let mut chunks: Vec<Option<(ArrowColumnChunk, usize)>> =
                (0..writers.len()).map(|_| None).collect();
            for &l in &order {
                let writer = writers[l].take().expect("one writer a leaf");
                let (chunk, last) = encode(
                    &self.leaves[l],
                    writer,
                    bound,
                    Some((&mut mem, self.rule.bytes)),
                )?;
                bound = last;
                chunks[l] = Some((chunk, last));
            }
            // Every leaf holds writes 0..=bound: the row group ends at the
            // first of them the rule closes it after.
            let end = (0..=bound)
                .find(|&i| cum[i] >= self.rule.rows || mem[i] >= self.rule.bytes)
                .unwrap_or(bound);
            let redo = chunks
                .iter()
                .any(|c| c.as_ref().is_some_and(|c| c.1 != end));
            let mut again = match redo {
                true => Some(self.factory.create_column_writers(group)?.into_iter()),
                false => None,
            };
            let mut row_group = self.file.next_row_group()?;
            for (l, slot) in chunks.into_iter().enumerate() {
                let writer = again.as_mut().map(|w| w.next().expect("one writer a leaf"));
                let (chunk, last) = slot.expect("every leaf encoded");
                let chunk = match writer {
                    Some(w) if last != end => {
                        drop(chunk);
                        encode(&self.leaves[l], w, end, None)?.0
                    }
                    _ => chunk,
                };
                chunk.append_to_row_group(&mut row_group)?;
            }
            row_group.close()?;
            for leaf in &mut self.leaves {
                leaf.drop_before(end + 1)?;
            }
            self.writes.drain(..=end);
        }
    }

    /// Closes the last row group and the file; the inner writer.
    pub fn into_inner(mut self) -> Result<W> {
        self.close_groups(true)?;
        self.file.into_inner()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Float32Array, Int16Array, Int32Array, Int8Array, StringArray, StructArray};
    use arrow::buffer::{NullBuffer, OffsetBuffer};
    use arrow::datatypes::Schema;
    use parquet::arrow::ArrowWriter;

    fn props() -> WriterProperties {
        crate::io::parquet::writer_properties("test")
    }

    /// A small generator, the same numbers every run.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self, n: u64) -> u64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 33) % n
        }
    }

    fn token_fields() -> Fields {
        let vec5 =
            DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, false)), 5);
        Fields::from(vec![
            Field::new("class", DataType::Utf8, false),
            Field::new("view", DataType::Int8, false),
            Field::new("cx", DataType::Float32, false),
            Field::new("vec", vec5, false),
        ])
    }

    fn schema() -> SchemaRef {
        let inner = Fields::from(vec![
            Field::new("a", DataType::Int32, true),
            Field::new("b", DataType::Utf8, false),
        ]);
        Arc::new(Schema::new(vec![
            Field::new("name", DataType::Utf8, true),
            Field::new("t", DataType::Int32, false),
            Field::new(
                "tokens",
                DataType::List(Arc::new(Field::new(
                    "item",
                    DataType::Struct(token_fields()),
                    false,
                ))),
                false,
            ),
            Field::new(
                "ids",
                DataType::List(Arc::new(Field::new("item", DataType::Int16, true))),
                true,
            ),
            Field::new("pair", DataType::Struct(inner), true),
        ]))
    }

    /// A batch of `n` rows whose token lists hold up to `per_row` tokens.
    fn batch(g: &mut Lcg, n: usize, per_row: u64) -> RecordBatch {
        let names = StringArray::from_iter((0..n).map(|_| match g.next(5) {
            0 => None,
            k => Some(format!("ep{}", k * 7 + g.next(3))),
        }));
        let t = Int32Array::from_iter_values((0..n).map(|_| g.next(1000) as i32));
        let mut offsets = vec![0i32];
        for _ in 0..n {
            offsets.push(offsets.last().unwrap() + g.next(per_row + 1) as i32);
        }
        let m = *offsets.last().unwrap() as usize;
        let class = StringArray::from_iter_values((0..m).map(|_| format!("C{}", g.next(40))));
        let view = Int8Array::from_iter_values((0..m).map(|_| g.next(8) as i8));
        let cx = Float32Array::from_iter_values((0..m).map(|_| g.next(100_000) as f32 / 7.0));
        let flat = Float32Array::from_iter_values((0..m * 5).map(|_| g.next(3000) as f32 / 3.0));
        let vec5 = FixedSizeListArray::try_new(
            Arc::new(Field::new("item", DataType::Float32, false)),
            5,
            Arc::new(flat),
            None,
        )
        .unwrap();
        let tokens = StructArray::try_new(
            token_fields(),
            vec![
                Arc::new(class),
                Arc::new(view),
                Arc::new(cx),
                Arc::new(vec5),
            ],
            None,
        )
        .unwrap();
        let tokens = ListArray::try_new(
            Arc::new(Field::new("item", DataType::Struct(token_fields()), false)),
            OffsetBuffer::new(offsets.into()),
            Arc::new(tokens),
            None,
        )
        .unwrap();
        let mut id_offsets = vec![0i32];
        let mut valid = Vec::new();
        for _ in 0..n {
            let k = g.next(4) as i32;
            valid.push(k != 0);
            id_offsets.push(id_offsets.last().unwrap() + k);
        }
        let ids_n = *id_offsets.last().unwrap() as usize;
        let ids =
            Int16Array::from_iter((0..ids_n).map(|_| (g.next(6) != 0).then(|| g.next(50) as i16)));
        let ids = ListArray::try_new(
            Arc::new(Field::new("item", DataType::Int16, true)),
            OffsetBuffer::new(id_offsets.into()),
            Arc::new(ids),
            Some(NullBuffer::from(valid)),
        )
        .unwrap();
        let a = Int32Array::from_iter((0..n).map(|_| (g.next(3) != 0).then(|| g.next(9) as i32)));
        let b = StringArray::from_iter_values((0..n).map(|_| format!("b{}", g.next(4))));
        let pair_valid: Vec<bool> = (0..n).map(|_| g.next(4) != 0).collect();
        let pair = StructArray::try_new(
            Fields::from(vec![
                Field::new("a", DataType::Int32, true),
                Field::new("b", DataType::Utf8, false),
            ]),
            vec![Arc::new(a), Arc::new(b)],
            Some(NullBuffer::from(pair_valid)),
        )
        .unwrap();
        RecordBatch::try_new(
            schema(),
            vec![
                Arc::new(names),
                Arc::new(t),
                Arc::new(tokens),
                Arc::new(ids),
                Arc::new(pair),
            ],
        )
        .unwrap()
    }

    /// What the shards were written with: an `ArrowWriter` flushed by the
    /// rule after each write.
    fn reference(batches: &[RecordBatch], rule: RowGroupRule) -> Vec<u8> {
        let mut w = ArrowWriter::try_new(Vec::new(), schema(), Some(props())).unwrap();
        for b in batches {
            if b.num_rows() == 0 {
                continue;
            }
            w.write(b).unwrap();
            if w.in_progress_rows() >= rule.rows || w.memory_size() >= rule.bytes {
                w.flush().unwrap();
            }
        }
        w.into_inner().unwrap()
    }

    fn columnar(batches: &[RecordBatch], rule: RowGroupRule) -> Vec<u8> {
        let dir = tempfile::tempdir().unwrap();
        let mut w =
            ColumnarWriter::try_new(Vec::new(), schema(), props(), dir.path(), rule).unwrap();
        for b in batches {
            w.write(b).unwrap();
            // The spill files have no names: nothing to leave behind.
            assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        }
        w.into_inner().unwrap()
    }

    #[test]
    fn the_bytes_of_an_arrow_writer_closing_row_groups_by_the_same_rule() {
        let mut g = Lcg(7);
        let batches: Vec<RecordBatch> = (0..60)
            .map(|i| {
                let n = if i % 9 == 4 { 0 } else { g.next(400) as usize };
                let per_row = if i % 13 == 0 { 60 } else { 8 };
                batch(&mut g, n, per_row)
            })
            .collect();
        for (rows, bytes) in [
            (10_000, 16 << 20),
            (1_000, 16 << 20),
            (10_000, 256 << 10),
            (10_000, 2 << 20),
            (10_000, 3 << 20),
            (700, 2 << 20),
            (1, 16 << 20),
        ] {
            let rule = RowGroupRule { rows, bytes };
            let want = reference(&batches, rule);
            let groups = parquet::file::reader::FileReader::metadata(
                &parquet::file::serialized_reader::SerializedFileReader::new(bytes::Bytes::from(
                    want.clone(),
                ))
                .unwrap(),
            )
            .num_row_groups();
            assert!(groups >= 1);
            assert_eq!(
                columnar(&batches, rule),
                want,
                "rows {rows}, bytes {bytes} ({groups} row groups)"
            );
        }
        // Nothing written: the file of no row group.
        let rule = RowGroupRule {
            rows: 10,
            bytes: 1 << 20,
        };
        assert_eq!(columnar(&[], rule), reference(&[], rule));
    }
}
