//! Sharded Parquet tables: bounded episodes per shard, row groups cut at
//! episode boundaries, zstd, temp names renamed to the Hugging Face
//! `part-00000-of-00012.parquet` convention once the shard count is known.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::RecordBatch;
use arrow::datatypes::SchemaRef;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use sha2::{Digest, Sha256};

use super::columnar::{ColumnarWriter, RowGroupRule};
use super::IoError;

/// Key of the schema version in Arrow schema metadata and file metadata.
pub const SCHEMA_VERSION_KEY: &str = "schema_version";

/// Rows after which a row group is closed at the next episode boundary.
pub const ROW_GROUP_ROWS: usize = 10_000;

/// Buffered bytes after which a row group is closed at the next episode
/// boundary too: rows with token lists are large, and the writer holds a
/// row group's encoded pages in memory until it closes.
pub const ROW_GROUP_BYTES: usize = 16 << 20;

/// A finished output file: path relative to the output root, rows, sha256.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct OutputFile {
    /// Path relative to `OUT`, with `/` separators.
    pub path: String,
    /// Number of rows.
    pub rows: u64,
    /// Lowercase hex sha256 of the file's bytes.
    pub sha256: String,
}

/// A `Write` that hashes what passes through it.
pub struct HashingWriter<W: Write> {
    inner: W,
    hasher: Sha256,
}

impl<W: Write> HashingWriter<W> {
    /// Wraps a writer.
    pub fn new(inner: W) -> Self {
        HashingWriter {
            inner,
            hasher: Sha256::new(),
        }
    }

    /// The inner writer and the hex digest of everything written.
    pub fn finish(self) -> (W, String) {
        (self.inner, hex(&self.hasher.finalize()))
    }
}

impl<W: Write> Write for HashingWriter<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// Lowercase hex sha256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// Lowercase hex of bytes.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Writer properties shared by every table: zstd, the schema version in the
/// footer too, row groups closed by the caller at episode boundaries.
pub fn writer_properties(schema_version: &str) -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(
            ZstdLevel::try_new(3).expect("valid zstd level"),
        ))
        .set_max_row_group_row_count(Some(usize::MAX))
        .set_key_value_metadata(Some(vec![KeyValue::new(
            SCHEMA_VERSION_KEY.to_string(),
            schema_version.to_string(),
        )]))
        .build()
}

/// [`writer_properties`] with the schema version a table's schema carries
/// in its metadata.
pub fn properties_of(schema: &SchemaRef) -> WriterProperties {
    let version = schema
        .metadata()
        .get(SCHEMA_VERSION_KEY)
        .cloned()
        .unwrap_or_default();
    writer_properties(&version)
}

type Sink = HashingWriter<BufWriter<File>>;

/// A shard's writer: an `ArrowWriter` whose row groups the shard closes,
/// or a [`ColumnarWriter`] closing them by the same rule, one leaf column
/// at a time.
enum FileWriter {
    Arrow(ArrowWriter<Sink>),
    Columnar(ColumnarWriter<Sink>),
}

impl FileWriter {
    fn write(&mut self, batch: &RecordBatch) -> parquet::errors::Result<()> {
        match self {
            FileWriter::Arrow(w) => {
                w.write(batch)?;
                if w.in_progress_rows() >= ROW_GROUP_ROWS || w.memory_size() >= ROW_GROUP_BYTES {
                    w.flush()?;
                }
                Ok(())
            }
            FileWriter::Columnar(w) => w.write(batch),
        }
    }

    fn into_inner(self) -> parquet::errors::Result<Sink> {
        match self {
            FileWriter::Arrow(w) => w.into_inner(),
            FileWriter::Columnar(w) => w.into_inner(),
        }
    }
}

/// Writes one table as shards of at most `episodes_per_shard` episodes into
/// a staging folder. A shard never holds two ALFRED splits (a new one starts
/// where the split changes), so the dataset card can map each split to its
/// own files.
pub struct ShardedWriter {
    dir: PathBuf,
    /// The table's folder name under `OUT`, e.g. `steps`.
    table: String,
    schema: SchemaRef,
    episodes_per_shard: usize,
    current: Option<(FileWriter, PathBuf, u64)>,
    episodes_in_shard: usize,
    /// The split of the open shard's episodes.
    split: Option<String>,
    done: Vec<(PathBuf, u64, String)>,
    suffix: Option<String>,
    leaf_by_leaf: bool,
}

impl ShardedWriter {
    /// Creates the staging folder `dir` for table `table`.
    pub fn new(
        dir: &Path,
        table: &str,
        schema: SchemaRef,
        episodes_per_shard: usize,
    ) -> Result<Self, IoError> {
        std::fs::create_dir_all(dir).map_err(|e| IoError::file(dir, e))?;
        Ok(ShardedWriter {
            dir: dir.to_path_buf(),
            table: table.to_string(),
            schema,
            episodes_per_shard: episodes_per_shard.max(1),
            current: None,
            episodes_in_shard: 0,
            split: None,
            done: Vec::new(),
            suffix: None,
            leaf_by_leaf: false,
        })
    }

    /// Names the files `<tag>.part-IIIII-of-NNNNN.parquet`, the files of one
    /// shard of a sharded run (`shard-00001-of-00004.part-00000-of-00002.parquet`):
    /// sorted by name, the shards' files list the episodes in order.
    pub fn with_shard(mut self, suffix: Option<String>) -> Self {
        self.suffix = suffix;
        self
    }

    /// Encodes a row group one leaf column at a time ([`ColumnarWriter`]):
    /// the same bytes, in memory that does not grow with the rows or the
    /// row group. Each row group's leaves are encoded until the row group
    /// is found to end: where it ends by the writer's memory (large rows,
    /// as token lists), leaves are encoded again, so a table of such rows
    /// is written faster without.
    pub fn leaf_by_leaf(mut self) -> Self {
        self.leaf_by_leaf = true;
        self
    }

    fn open(&mut self) -> Result<(), IoError> {
        let path = self.dir.join(format!("part-{:05}.tmp", self.done.len()));
        let file = File::create(&path).map_err(|e| IoError::file(&path, e))?;
        let sink = HashingWriter::new(BufWriter::new(file));
        let props = properties_of(&self.schema);
        let writer = match self.leaf_by_leaf {
            // One leaf column's writer alive at a time, the open row
            // group's rows and pages in unnamed files beside the shard
            // (same bytes).
            true => ColumnarWriter::try_new(
                sink,
                Arc::clone(&self.schema),
                props,
                &self.dir,
                RowGroupRule {
                    rows: ROW_GROUP_ROWS,
                    bytes: ROW_GROUP_BYTES,
                },
            )
            .map(FileWriter::Columnar),
            false => ArrowWriter::try_new(sink, Arc::clone(&self.schema), Some(props))
                .map(FileWriter::Arrow),
        }
        .map_err(|e| IoError::parquet(&path, e))?;
        self.current = Some((writer, path, 0));
        Ok(())
    }

    fn close(&mut self) -> Result<(), IoError> {
        if let Some((writer, path, rows)) = self.current.take() {
            let hashing = writer
                .into_inner()
                .map_err(|e| IoError::parquet(&path, e))?;
            let (mut buf, sha) = hashing.finish();
            buf.flush().map_err(|e| IoError::file(&path, e))?;
            buf.get_ref().sync_all().ok();
            self.done.push((path, rows, sha));
        }
        self.episodes_in_shard = 0;
        Ok(())
    }

    /// Appends the rows (possibly none) of one episode of ALFRED split
    /// `split`; the episode counts towards the shard size either way.
    pub fn write_episode(&mut self, split: &str, batch: &RecordBatch) -> Result<(), IoError> {
        if self.current.is_some() && self.split.as_deref() != Some(split) {
            self.close()?;
        }
        if self.current.is_none() {
            self.open()?;
            self.split = Some(split.to_string());
        }
        let (writer, path, rows) = self.current.as_mut().expect("open shard");
        if batch.num_rows() > 0 {
            writer.write(batch).map_err(|e| IoError::parquet(path, e))?;
            *rows += batch.num_rows() as u64;
        }
        self.episodes_in_shard += 1;
        if self.episodes_in_shard >= self.episodes_per_shard {
            self.close()?;
        }
        Ok(())
    }

    /// Closes the last shard and renames every shard to
    /// `part-IIIII-of-NNNNN.parquet`. An empty table still gets one (empty)
    /// shard, so readers always find the schema.
    pub fn finish(mut self) -> Result<Vec<OutputFile>, IoError> {
        if self.current.is_none() && self.done.is_empty() {
            self.open()?;
        }
        self.close()?;
        let n = self.done.len();
        let mut out = Vec::with_capacity(n);
        for (i, (tmp, rows, sha)) in self.done.into_iter().enumerate() {
            let name = match &self.suffix {
                Some(tag) => format!("{tag}.{}", shard_name(i, n)),
                None => shard_name(i, n),
            };
            let dest = self.dir.join(&name);
            std::fs::rename(&tmp, &dest).map_err(|e| IoError::file(&dest, e))?;
            out.push(OutputFile {
                path: format!("{}/{}", self.table, name),
                rows,
                sha256: sha,
            });
        }
        Ok(out)
    }
}

/// `part-00003-of-00012.parquet`.
pub fn shard_name(i: usize, n: usize) -> String {
    format!("part-{i:05}-of-{n:05}.parquet")
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Int32Array, RecordBatch};
    use arrow::datatypes::{DataType, Field, Schema};
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    use std::collections::HashMap;

    fn schema() -> SchemaRef {
        Arc::new(
            Schema::new(vec![Field::new("v", DataType::Int32, false)]).with_metadata(
                HashMap::from([(SCHEMA_VERSION_KEY.to_string(), "7".to_string())]),
            ),
        )
    }

    #[test]
    fn a_shard_never_holds_two_splits() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = ShardedWriter::new(dir.path(), "t", schema(), 10).unwrap();
        for (ep, split) in [
            "train",
            "train",
            "valid_seen",
            "valid_unseen",
            "valid_unseen",
        ]
        .iter()
        .enumerate()
        {
            let batch = RecordBatch::try_new(
                schema(),
                vec![Arc::new(Int32Array::from(vec![ep as i32; 2]))],
            )
            .unwrap();
            w.write_episode(split, &batch).unwrap();
        }
        let files = w.finish().unwrap();
        assert_eq!(files.iter().map(|f| f.rows).collect::<Vec<_>>(), [4, 2, 4]);
        assert_eq!(files[2].path, "t/part-00002-of-00003.parquet");
    }

    #[test]
    fn shards_by_episode_and_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = ShardedWriter::new(dir.path(), "t", schema(), 2).unwrap();
        for ep in 0..5 {
            let batch =
                RecordBatch::try_new(schema(), vec![Arc::new(Int32Array::from(vec![ep; 3]))])
                    .unwrap();
            w.write_episode("train", &batch).unwrap();
        }
        let files = w.finish().unwrap();
        let names: Vec<_> = files.iter().map(|f| f.path.as_str()).collect();
        assert_eq!(
            names,
            [
                "t/part-00000-of-00003.parquet",
                "t/part-00001-of-00003.parquet",
                "t/part-00002-of-00003.parquet"
            ]
        );
        assert_eq!(files.iter().map(|f| f.rows).collect::<Vec<_>>(), [6, 6, 3]);
        let f = File::open(dir.path().join("part-00002-of-00003.parquet")).unwrap();
        let bytes = std::fs::read(dir.path().join("part-00002-of-00003.parquet")).unwrap();
        assert_eq!(files[2].sha256, hex(&Sha256::digest(&bytes)));
        let reader = ParquetRecordBatchReaderBuilder::try_new(f).unwrap();
        assert_eq!(
            reader.schema().metadata().get(SCHEMA_VERSION_KEY).unwrap(),
            "7"
        );
        let kv = reader
            .metadata()
            .file_metadata()
            .key_value_metadata()
            .unwrap();
        assert!(kv
            .iter()
            .any(|k| k.key == SCHEMA_VERSION_KEY && k.value.as_deref() == Some("7")));
        assert!(matches!(
            reader.metadata().row_group(0).column(0).compression(),
            Compression::ZSTD(_)
        ));
        let batches: Vec<_> = reader.build().unwrap().map(|b| b.unwrap()).collect();
        let col = batches[0]
            .column(0)
            .as_any()
            .downcast_ref::<Int32Array>()
            .unwrap();
        assert_eq!(col.values().to_vec(), vec![4, 4, 4]);
    }

    #[test]
    fn empty_table_has_one_shard() {
        let dir = tempfile::tempdir().unwrap();
        let w = ShardedWriter::new(dir.path(), "t", schema(), 2).unwrap();
        let files = w.finish().unwrap();
        assert_eq!(files.len(), 1);
        assert_eq!(files[0].rows, 0);
        assert!(dir.path().join("part-00000-of-00001.parquet").exists());
    }
}
