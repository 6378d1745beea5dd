//! A one-row-group Parquet file written a batch at a time, with the same
//! bytes as one `ArrowWriter::write` of every row at once, in memory that
//! does not grow with the rows.
//!
//! A column chunk is contiguous in the file, so a writer fed whole rows
//! holds every column's writer (its page being filled, its dictionary, its
//! finished pages) until the last row. This one writes each batch's
//! columns as they come to unnamed files of their own (Arrow IPC, beside
//! the output), and at the end encodes the columns one after the other,
//! each read back a batch at a time: one column writer is alive at a time.
//!
//! The writer's pages depend on how rows are handed to it: a column that
//! is all valid (no null buffer) or all null in a write is encoded in runs
//! of `data_page_row_count_limit` rows, any other column in runs of
//! `write_batch_size` rows, and a page is only ever cut between runs. So a
//! column is fed to its writer in the runs one write of the whole table
//! would make, counted from the first row: a nullable column with no null,
//! or nothing but nulls, in runs of the page's row limit, any other in runs
//! of the write batch size. At most a run of rows is pending.

use std::path::Path;
use std::sync::Arc;

use arrow::array::{make_array, Array, ArrayRef, MutableArrayData, RecordBatch};
use arrow::datatypes::SchemaRef;
use parquet::arrow::arrow_writer::{compute_leaves, ArrowColumnWriter, ArrowRowGroupWriterFactory};
use parquet::arrow::{add_encoded_arrow_schema_to_metadata, ArrowSchemaConverter};
use parquet::errors::{ParquetError, Result};
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;

use super::spill::LeafSpill;

/// Rows waiting to be handed to a column writer in runs of `run` rows.
struct Feed {
    writer: ArrowColumnWriter,
    run: usize,
    pending: Vec<ArrayRef>,
    pending_rows: usize,
}

impl Feed {
    fn push(&mut self, field: &arrow::datatypes::Field, a: ArrayRef) -> Result<()> {
        self.pending_rows += a.len();
        self.pending.push(a);
        if self.pending_rows < self.run {
            return Ok(());
        }
        let parts: Vec<&dyn Array> = self.pending.iter().map(|a| a.as_ref()).collect();
        let all = arrow::compute::concat(&parts)?;
        self.pending.clear();
        let mut at = 0;
        while all.len() - at >= self.run {
            self.write(field, &all.slice(at, self.run))?;
            at += self.run;
        }
        self.pending_rows = all.len() - at;
        if self.pending_rows > 0 {
            // A copy of the rest, so the concatenated rows are freed now
            // (a slice would keep all of them until the next run).
            let data = all.to_data();
            let mut rest = MutableArrayData::new(vec![&data], false, self.pending_rows);
            rest.try_extend(0, at, all.len())?;
            self.pending.push(make_array(rest.freeze()));
        }
        Ok(())
    }

    fn write(&mut self, field: &arrow::datatypes::Field, a: &ArrayRef) -> Result<()> {
        for leaf in compute_leaves(field, a)? {
            self.writer.write(&leaf)?;
        }
        Ok(())
    }

    fn finish(mut self, field: &arrow::datatypes::Field) -> Result<ArrowColumnWriter> {
        let parts: Vec<&dyn Array> = self.pending.iter().map(|a| a.as_ref()).collect();
        if !parts.is_empty() {
            let rest = arrow::compute::concat(&parts)?;
            self.write(field, &rest)?;
        }
        Ok(self.writer)
    }
}

/// One column's rows so far, in an unnamed file, and how many were null.
struct Spilled {
    rows: LeafSpill,
    nulls: usize,
}

/// A Parquet file of one row group (or none, without rows), written from
/// batches of a flat schema (no nested columns).
pub struct OneGroupWriter {
    file: SerializedFileWriter<Vec<u8>>,
    factory: ArrowRowGroupWriterFactory,
    schema: SchemaRef,
    columns: Vec<Spilled>,
    /// Runs of a mixed column and of a column of one kind, per column.
    runs: Vec<(usize, usize)>,
    rows: usize,
}

impl OneGroupWriter {
    /// A writer of `schema` with `props`, as `ArrowWriter::try_new` would
    /// make it; the columns wait in unnamed files in `spill_dir` (which
    /// must exist).
    pub fn try_new(
        schema: SchemaRef,
        mut props: WriterProperties,
        spill_dir: &Path,
    ) -> Result<Self> {
        let descr = ArrowSchemaConverter::new()
            .with_coerce_types(props.coerce_types())
            .convert(&schema)?;
        if descr.num_columns() != schema.fields().len() {
            return Err(ParquetError::General(
                "OneGroupWriter writes flat schemas only".into(),
            ));
        }
        add_encoded_arrow_schema_to_metadata(&schema, &mut props);
        let write_batch = props.write_batch_size();
        let runs = (0..descr.num_columns())
            .map(|i| {
                let limit = props.column_data_page_row_count_limit(descr.column(i).path());
                (write_batch, limit)
            })
            .collect();
        let file = SerializedFileWriter::new(Vec::new(), descr.root_schema_ptr(), Arc::new(props))?;
        let factory = ArrowRowGroupWriterFactory::try_new(&file, Arc::clone(&schema))?;
        let dir: Arc<Path> = Arc::from(spill_dir);
        let columns = schema
            .fields()
            .iter()
            .map(|field| Spilled {
                rows: LeafSpill::new(&dir, Arc::clone(field)),
                nulls: 0,
            })
            .collect();
        Ok(OneGroupWriter {
            file,
            factory,
            schema,
            columns,
            runs,
            rows: 0,
        })
    }

    /// Appends a batch's rows.
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        if batch.schema().fields() != self.schema.fields() {
            return Err(ParquetError::General(
                "the batch's schema is not the writer's".into(),
            ));
        }
        self.rows += batch.num_rows();
        for (c, a) in self.columns.iter_mut().zip(batch.columns()) {
            c.nulls += a.logical_null_count();
            c.rows.push(Arc::clone(a))?;
        }
        Ok(())
    }

    /// The file's bytes.
    pub fn into_inner(mut self) -> Result<Vec<u8>> {
        if self.rows > 0 {
            let mut group = self.file.next_row_group()?;
            let writers = self.factory.create_column_writers(0)?;
            for ((c, writer), (mixed_run, uniform_run)) in
                self.columns.into_iter().zip(writers).zip(self.runs)
            {
                // A nullable column with no null (written without a null
                // buffer) or nothing but nulls is of one kind; any other
                // (a required one has no null buffer to be uniform in) is
                // mixed.
                let field = c.rows.field();
                let uniform = field.is_nullable() && (c.nulls == 0 || c.nulls == self.rows);
                let mut feed = Feed {
                    writer,
                    run: if uniform { uniform_run } else { mixed_run },
                    pending: Vec::new(),
                    pending_rows: 0,
                };
                for i in 0..c.rows.writes() {
                    feed.push(field, c.rows.get(i)?)?;
                }
                feed.finish(field)?
                    .close()?
                    .append_to_row_group(&mut group)?;
            }
            group.close()?;
        }
        self.file.into_inner()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Float64Array, Int32Array, StringArray};
    use arrow::datatypes::{DataType, Field, Schema};

    fn props() -> WriterProperties {
        crate::io::parquet::writer_properties("test")
    }

    fn once(schema: &SchemaRef, batch: &RecordBatch) -> Vec<u8> {
        let mut w =
            parquet::arrow::ArrowWriter::try_new(Vec::new(), Arc::clone(schema), Some(props()))
                .unwrap();
        w.write(batch).unwrap();
        w.into_inner().unwrap()
    }

    fn in_batches(schema: &SchemaRef, batch: &RecordBatch, size: usize) -> Vec<u8> {
        let spill = tempfile::tempdir().unwrap();
        let mut w = OneGroupWriter::try_new(Arc::clone(schema), props(), spill.path()).unwrap();
        let mut at = 0;
        while at < batch.num_rows() {
            let n = size.min(batch.num_rows() - at);
            w.write(&batch.slice(at, n)).unwrap();
            at += n;
        }
        w.into_inner().unwrap()
    }

    /// Columns of each kind: never null, always null, null in long runs
    /// (whole batches of one kind), null here and there, and not nullable.
    #[test]
    fn batches_give_the_bytes_of_one_write() {
        let n = 70_123;
        let schema = Arc::new(Schema::new(vec![
            Field::new("valid", DataType::Int32, true),
            Field::new("null", DataType::Float64, true),
            Field::new("runs", DataType::Utf8, true),
            Field::new("sparse", DataType::Int32, true),
            Field::new("required", DataType::Int32, false),
        ]));
        let cols: Vec<ArrayRef> = vec![
            Arc::new(Int32Array::from_iter_values((0..n).map(|i| i % 7))),
            Arc::new(Float64Array::from(vec![None::<f64>; n as usize])),
            Arc::new(StringArray::from_iter(
                (0..n).map(|i| ((i / 9000) % 2 == 0).then(|| format!("s{}", i % 13))),
            )),
            Arc::new(Int32Array::from_iter(
                (0..n).map(|i| (i % 5 != 0).then_some(i)),
            )),
            Arc::new(Int32Array::from_iter_values(0..n)),
        ];
        let batch = RecordBatch::try_new(Arc::clone(&schema), cols).unwrap();
        let one = once(&schema, &batch);
        for size in [1, 1000, 1024, 8192, 20_000, 33_333, n as usize] {
            if size == 1 {
                // Every row a batch of its own: a slow run, kept short.
                let short = batch.slice(0, 3000);
                assert_eq!(in_batches(&schema, &short, 1), once(&schema, &short));
                continue;
            }
            assert_eq!(in_batches(&schema, &batch, size), one, "batches of {size}");
        }
        let empty = batch.slice(0, 0);
        assert_eq!(in_batches(&schema, &empty, 10), once(&schema, &empty));
    }
}
