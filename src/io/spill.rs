//! Unnamed files beside the output that hold what a Parquet writer would
//! otherwise keep on the heap until a row group closes: the rows of the
//! open row group, one file per leaf column ([`LeafSpill`]), and the
//! finished pages of its column chunks ([`SpillFactory`]).
//!
//! The files are created with no name (nothing is left behind, even by a
//! killed run) in a folder of the output.

use std::fs::File;
use std::io::BufReader;
use std::os::unix::fs::FileExt;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{ArrayRef, RecordBatch};
use arrow::datatypes::{FieldRef, Schema, SchemaRef};
use arrow::ipc::reader::StreamReader;
use arrow::ipc::writer::StreamWriter;
use bytes::Bytes;
use parquet::arrow::arrow_writer::{PageKey, PageStore, PageStoreArgs, PageStoreFactory};
use parquet::errors::{ParquetError, Result};

/// Bytes of a column chunk's pages kept on the heap before they go to a
/// file: small chunks never open one.
pub const KEEP_BYTES: usize = 64 << 10;

fn spill_error(dir: &Path, e: impl std::fmt::Display) -> ParquetError {
    ParquetError::General(format!("spill file in {}: {e}", dir.display()))
}

fn unnamed(dir: &Path) -> Result<File> {
    tempfile::tempfile_in(dir).map_err(|e| spill_error(dir, e))
}

/// One leaf column's arrays, one per write, each stored as an Arrow IPC
/// stream of its own in an unnamed file.
pub struct LeafSpill {
    dir: Arc<Path>,
    schema: SchemaRef,
    file: Option<File>,
    end: u64,
    /// Where each write's stream is.
    writes: Vec<(u64, usize)>,
}

impl LeafSpill {
    /// A spill of arrays of `field`, its file in `dir`.
    pub fn new(dir: &Arc<Path>, field: FieldRef) -> Self {
        LeafSpill {
            dir: Arc::clone(dir),
            schema: Arc::new(Schema::new(vec![field])),
            file: None,
            end: 0,
            writes: Vec::new(),
        }
    }

    /// The field the arrays are of.
    pub fn field(&self) -> &FieldRef {
        &self.schema.fields()[0]
    }

    /// Writes stored.
    pub fn writes(&self) -> usize {
        self.writes.len()
    }

    /// Bytes of the writes stored (those dropped no longer count, though
    /// the file keeps them until it is emptied).
    pub fn bytes(&self) -> u64 {
        self.writes.iter().map(|&(_, len)| len as u64).sum()
    }

    /// Stores the next write's array.
    pub fn push(&mut self, array: ArrayRef) -> Result<()> {
        let batch = RecordBatch::try_new(Arc::clone(&self.schema), vec![array])?;
        let mut w = StreamWriter::try_new(Vec::new(), &self.schema)?;
        w.write(&batch)?;
        let buf = w.into_inner()?;
        if self.file.is_none() {
            self.file = Some(unnamed(&self.dir)?);
        }
        let file = self.file.as_ref().expect("opened above");
        file.write_all_at(&buf, self.end)
            .map_err(|e| spill_error(&self.dir, e))?;
        self.writes.push((self.end, buf.len()));
        self.end += buf.len() as u64;
        Ok(())
    }

    /// The array of write `i`.
    pub fn get(&self, i: usize) -> Result<ArrayRef> {
        let (at, len) = self.writes[i];
        let file = self.file.as_ref().expect("a stored write has a file");
        let reader = BufReader::new(Slice {
            file,
            at,
            left: len as u64,
        });
        let mut stream = StreamReader::try_new(reader, None)?;
        let batch = stream
            .next()
            .ok_or_else(|| spill_error(&self.dir, "a stored write has no batch"))??;
        Ok(std::sync::Arc::clone(batch.column(0)))
    }

    /// Forgets writes before `i` (their bytes stay until every write is
    /// forgotten, when the file is emptied).
    pub fn drop_before(&mut self, i: usize) -> Result<()> {
        self.writes.drain(..i);
        if self.writes.is_empty() {
            if let Some(f) = &self.file {
                f.set_len(0).map_err(|e| spill_error(&self.dir, e))?;
            }
            self.end = 0;
        }
        Ok(())
    }
}

/// A byte range of a file, read front to back.
struct Slice<'a> {
    file: &'a File,
    at: u64,
    left: u64,
}

impl std::io::Read for Slice<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = (buf.len() as u64).min(self.left) as usize;
        if n == 0 {
            return Ok(0);
        }
        let n = self.file.read_at(&mut buf[..n], self.at)?;
        self.at += n as u64;
        self.left -= n as u64;
        Ok(n)
    }
}

/// Makes a [`SpillStore`] per column chunk, its file (if any) in `dir`.
#[derive(Debug, Clone)]
pub struct SpillFactory {
    dir: Arc<Path>,
}

impl SpillFactory {
    /// Page files go to `dir`, which must exist.
    pub fn new(dir: &Arc<Path>) -> Arc<Self> {
        Arc::new(SpillFactory {
            dir: Arc::clone(dir),
        })
    }
}

impl PageStoreFactory for SpillFactory {
    fn create(&self, _args: &PageStoreArgs<'_>) -> Result<Box<dyn PageStore>> {
        Ok(Box::new(SpillStore {
            dir: Arc::clone(&self.dir),
            file: None,
            end: 0,
            slots: Vec::new(),
            resident: 0,
            held: 0,
        }))
    }
}

/// Where one page is.
#[derive(Debug)]
enum Slot {
    Heap(Bytes),
    File { at: u64, len: usize },
    Taken,
}

/// One column chunk's finished pages: the first [`KEEP_BYTES`] on the
/// heap, the rest in an unnamed file.
#[derive(Debug)]
pub struct SpillStore {
    dir: Arc<Path>,
    file: Option<File>,
    end: u64,
    slots: Vec<Slot>,
    /// Bytes on the heap.
    resident: usize,
    /// Bytes given and not yet taken back, on the heap or in the file.
    held: usize,
}

impl PageStore for SpillStore {
    fn put(&mut self, value: Bytes) -> Result<PageKey> {
        let key = PageKey::new(self.slots.len() as u64);
        self.held += value.len();
        if self.file.is_none() && self.resident + value.len() <= KEEP_BYTES {
            self.resident += value.len();
            self.slots.push(Slot::Heap(value));
            return Ok(key);
        }
        if self.file.is_none() {
            self.file = Some(unnamed(&self.dir)?);
        }
        let file = self.file.as_ref().expect("opened above");
        file.write_all_at(&value, self.end)
            .map_err(|e| spill_error(&self.dir, e))?;
        self.slots.push(Slot::File {
            at: self.end,
            len: value.len(),
        });
        self.end += value.len() as u64;
        Ok(key)
    }

    fn take(&mut self, key: PageKey) -> Result<Bytes> {
        let slot = self
            .slots
            .get_mut(key.get() as usize)
            .ok_or_else(|| ParquetError::General(format!("no page {} in the store", key.get())))?;
        let bytes = match std::mem::replace(slot, Slot::Taken) {
            Slot::Heap(b) => {
                self.resident -= b.len();
                b
            }
            Slot::File { at, len } => {
                let mut buf = vec![0u8; len];
                let file = self.file.as_ref().expect("a page in the file has one");
                file.read_exact_at(&mut buf, at)
                    .map_err(|e| spill_error(&self.dir, e))?;
                Bytes::from(buf)
            }
            Slot::Taken => {
                return Err(ParquetError::General(format!(
                    "page {} was already taken",
                    key.get()
                )))
            }
        };
        self.held -= bytes.len();
        Ok(bytes)
    }

    /// Every byte held, on the heap or not: what the heap store would say,
    /// so that a writer's `memory_size` is what it is with the heap store.
    fn memory_size(&self) -> usize {
        self.held
    }
}
