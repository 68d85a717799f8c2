//! Named tensors in safetensors files: the one writer ([`TensorWriter`]) and the one reader
//! ([`TensorFile`]) every file of the crate goes through — models, training checkpoints, data
//! sets, recognizers, stored alignments, spectra, samples and maps.
//!
//! The writer stores f64, f32, f16, i64 and i32 tensors (row-major, little-endian) with string
//! metadata and writes the file through [`write_atomic`](super::write::write_atomic): a reader
//! never sees half a file. The reader checks the header once (offsets, sizes, the buffer's
//! length) and hands out tensors decoded to `f64`, refusing dtypes the caller does not accept,
//! shapes it does not expect and entries that are not finite. Every error is a
//! [`TensorError`] that names the file and, where one is at fault, the tensor.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Metadata, TensorView};
pub use safetensors::Dtype;
use safetensors::SafeTensors;

/// What is wrong with a tensor file: an I/O error, or a format problem naming the file, the
/// tensor (where one is at fault) and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum TensorError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {what}", path.display())]
    Format {
        path: PathBuf,
        /// The tensor at fault, if one is.
        tensor: Option<String>,
        /// What is wrong, in words that name the tensor or metadata entry.
        what: String,
    },
}

impl TensorError {
    /// The file it is about.
    pub fn path(&self) -> &Path {
        match self {
            TensorError::Io { path, .. } | TensorError::Format { path, .. } => path,
        }
    }

    /// What is wrong, without the path (for errors that carry the path themselves).
    pub fn what(&self) -> String {
        match self {
            TensorError::Io { source, .. } => source.to_string(),
            TensorError::Format { what, .. } => what.clone(),
        }
    }
}

/// A tensor file to write: named tensors and string metadata (safetensors lays the tensors out
/// by dtype, then name).
#[derive(Default)]
pub struct TensorWriter {
    tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
    metadata: HashMap<String, String>,
}

impl TensorWriter {
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets the metadata entry `key`.
    pub fn meta(&mut self, key: &str, value: impl Into<String>) -> &mut Self {
        self.metadata.insert(key.to_string(), value.into());
        self
    }

    fn push(&mut self, name: &str, dtype: Dtype, shape: &[usize], len: usize, bytes: Vec<u8>) {
        assert_eq!(
            shape.iter().product::<usize>(),
            len,
            "tensor `{name}`: shape {shape:?} does not hold {len} entries"
        );
        assert!(
            self.tensors.iter().all(|t| t.0 != name),
            "tensor `{name}` written twice"
        );
        self.tensors
            .push((name.to_string(), dtype, shape.to_vec(), bytes));
    }

    /// An F64 tensor.
    pub fn f64(&mut self, name: &str, shape: &[usize], v: &[f64]) -> &mut Self {
        let bytes = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.push(name, Dtype::F64, shape, v.len(), bytes);
        self
    }

    /// An F64 matrix as a row-major `[rows, cols]` tensor.
    pub fn mat(&mut self, name: &str, m: faer::MatRef<'_, f64>) -> &mut Self {
        self.f64(name, &[m.nrows(), m.ncols()], &row_major(m))
    }

    /// An F32 tensor of `f64` values (rounded to the nearest `f32`).
    pub fn f32(&mut self, name: &str, shape: &[usize], v: &[f64]) -> &mut Self {
        let bytes = v.iter().flat_map(|&x| (x as f32).to_le_bytes()).collect();
        self.push(name, Dtype::F32, shape, v.len(), bytes);
        self
    }

    /// An F16 tensor of `f64` values (rounded to the nearest half float).
    pub fn f16(&mut self, name: &str, shape: &[usize], v: &[f64]) -> &mut Self {
        let bytes = (v.iter())
            .flat_map(|&x| half::f16::from_f64(x).to_le_bytes())
            .collect();
        self.push(name, Dtype::F16, shape, v.len(), bytes);
        self
    }

    /// An I64 tensor.
    pub fn i64(&mut self, name: &str, shape: &[usize], v: &[i64]) -> &mut Self {
        let bytes = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.push(name, Dtype::I64, shape, v.len(), bytes);
        self
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let views: Vec<(&str, TensorView)> = (self.tensors.iter())
            .map(|(name, dtype, shape, bytes)| {
                let view = TensorView::new(*dtype, shape.clone(), bytes)
                    .expect("sizes checked when the tensor was added");
                (name.as_str(), view)
            })
            .collect();
        safetensors::tensor::serialize(views, Some(self.metadata.clone()))
            .expect("views checked when added")
    }

    /// Writes the file atomically (a temporary file beside `path`, then a rename).
    pub fn write(&self, path: &Path) -> Result<(), TensorError> {
        let bytes = self.to_bytes();
        super::write::write_atomic(path, |f| f.write_all(&bytes)).map_err(|source| {
            TensorError::Io {
                path: path.to_path_buf(),
                source,
            }
        })
    }
}

/// A matrix's entries row by row, as tensors store them.
pub fn row_major(m: faer::MatRef<'_, f64>) -> Vec<f64> {
    (0..m.nrows())
        .flat_map(|i| (0..m.ncols()).map(move |j| m[(i, j)]))
        .collect()
}

/// A tensor's shape and its entries as `f64`, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

/// A tensor file read whole, its header checked.
pub struct TensorFile<'a> {
    path: PathBuf,
    bytes: Cow<'a, [u8]>,
    /// Where the data begins (after the 8-byte length and the header).
    data_start: usize,
    header: Metadata,
    metadata: HashMap<String, String>,
}

impl TensorFile<'static> {
    /// Reads and checks the file at `path`.
    pub fn open(path: &Path) -> Result<Self, TensorError> {
        let bytes = std::fs::read(path).map_err(|source| TensorError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        TensorFile::parse(path, Cow::Owned(bytes))
    }
}

impl<'a> TensorFile<'a> {
    /// As [`TensorFile::open`], from bytes in memory (`path` names them in errors).
    pub fn from_bytes(path: &Path, bytes: &'a [u8]) -> Result<Self, TensorError> {
        TensorFile::parse(path, Cow::Borrowed(bytes))
    }

    fn parse(path: &Path, bytes: Cow<'a, [u8]>) -> Result<Self, TensorError> {
        let (n, header) = SafeTensors::read_metadata(&bytes).map_err(|e| TensorError::Format {
            path: path.to_path_buf(),
            tensor: None,
            what: format!("not a safetensors file ({e})"),
        })?;
        let metadata = header.metadata().clone().unwrap_or_default();
        Ok(TensorFile {
            path: path.to_path_buf(),
            bytes,
            data_start: 8 + n,
            header,
            metadata,
        })
    }

    /// The file's path (as given).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's length in bytes (a bound for sizes read from its metadata).
    pub fn byte_len(&self) -> usize {
        self.bytes.len()
    }

    /// An error about this file.
    pub fn error(&self, what: impl Into<String>) -> TensorError {
        TensorError::Format {
            path: self.path.clone(),
            tensor: None,
            what: what.into(),
        }
    }

    /// An error about tensor `name` of this file (`what` names it).
    pub fn tensor_error(&self, name: &str, what: impl Into<String>) -> TensorError {
        TensorError::Format {
            path: self.path.clone(),
            tensor: Some(name.to_string()),
            what: what.into(),
        }
    }

    /// All metadata entries.
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// The metadata entry `key`, if present.
    pub fn meta(&self, key: &str) -> Option<&str> {
        self.metadata.get(key).map(String::as_str)
    }

    /// The metadata entry `key`, or an error saying it is missing.
    pub fn require_meta(&self, key: &str) -> Result<&str, TensorError> {
        self.meta(key)
            .ok_or_else(|| self.error(format!("metadata has no `{key}` entry")))
    }

    /// Checks the `format` metadata entry is `expected`.
    pub fn check_format(&self, expected: &str) -> Result<(), TensorError> {
        match self.meta("format") {
            Some(f) if f == expected => Ok(()),
            Some(f) => Err(self.error(format!("format is `{f}`, expected `{expected}`"))),
            None => Err(self.error(format!(
                "metadata has no `format` entry (expected `{expected}`)"
            ))),
        }
    }

    /// The tensors' names, in the order their data lies in the file.
    pub fn names(&self) -> Vec<String> {
        self.header.offset_keys()
    }

    /// How many tensors the file holds.
    pub fn len(&self) -> usize {
        self.header.tensors().len()
    }

    /// Whether the file holds no tensor.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The shape of tensor `name`, if present.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.header.info(name).map(|i| i.shape.as_slice())
    }

    /// Tensor `name` decoded to `f64`, if its dtype is one of `accept` (F64, F32, F16, I64 or
    /// I32) and every entry is finite. `hint` follows "missing tensor `name`" when it is absent.
    pub fn tensor(&self, name: &str, accept: &[Dtype], hint: &str) -> Result<Tensor, TensorError> {
        let info = self
            .header
            .info(name)
            .ok_or_else(|| self.tensor_error(name, format!("missing tensor `{name}`{hint}")))?;
        if !accept.contains(&info.dtype) {
            let names: Vec<String> = accept.iter().map(|d| format!("{d:?}")).collect();
            return Err(self.tensor_error(
                name,
                format!(
                    "tensor `{name}` is {:?}, expected {}",
                    info.dtype,
                    names.join(" or ")
                ),
            ));
        }
        let (a, b) = info.data_offsets;
        let d = &self.bytes[self.data_start + a..self.data_start + b];
        let data: Vec<f64> = match info.dtype {
            Dtype::F64 => (d.chunks_exact(8))
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            Dtype::F32 => (d.chunks_exact(4))
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            Dtype::F16 => (d.chunks_exact(2))
                .map(|c| half::f16::from_le_bytes(c.try_into().unwrap()).to_f64())
                .collect(),
            Dtype::I64 => (d.chunks_exact(8))
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            Dtype::I32 => (d.chunks_exact(4))
                .map(|c| i32::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect(),
            other => {
                return Err(self.tensor_error(
                    name,
                    format!("tensor `{name}` is {other:?}, which this crate does not read"),
                ))
            }
        };
        if let Some(i) = data.iter().position(|x| !x.is_finite()) {
            return Err(self.tensor_error(name, format!("tensor `{name}` entry {i} is not finite")));
        }
        Ok(Tensor {
            shape: info.shape.clone(),
            data,
        })
    }

    /// As [`TensorFile::tensor`], checking the shape is `shape`; `expects` says who expects it
    /// ("expected", "the config expects").
    pub fn tensor_shaped(
        &self,
        name: &str,
        shape: &[usize],
        accept: &[Dtype],
        expects: &str,
    ) -> Result<Vec<f64>, TensorError> {
        if let Some(s) = self.shape(name) {
            if s != shape {
                return Err(self.tensor_error(
                    name,
                    format!("tensor `{name}` has shape {s:?}, {expects} {shape:?}"),
                ));
            }
        }
        let hint = format!(" (expected shape {shape:?})");
        Ok(self.tensor(name, accept, &hint)?.data)
    }

    /// As [`TensorFile::tensor`], checking the tensor has `rank` dimensions.
    pub fn tensor_of_rank(
        &self,
        name: &str,
        rank: usize,
        accept: &[Dtype],
        hint: &str,
    ) -> Result<Tensor, TensorError> {
        if let Some(s) = self.shape(name) {
            if s.len() != rank {
                return Err(self.tensor_error(
                    name,
                    format!("tensor `{name}` has shape {s:?}, expected {rank} dimensions"),
                ));
            }
        }
        self.tensor(name, accept, hint)
    }

    /// Integer tensor `name` (I64 or I32) as `usize`s, each below `below` (`what` names the
    /// range in the error).
    pub fn indices(
        &self,
        name: &str,
        below: usize,
        what: &str,
        hint: &str,
    ) -> Result<Vec<usize>, TensorError> {
        let t = self.tensor(name, &[Dtype::I64, Dtype::I32], hint)?;
        if let Some(i) = (t.data.iter()).position(|&x| !(x >= 0.0 && x < below as f64)) {
            return Err(self.tensor_error(
                name,
                format!(
                    "tensor `{name}` entry {i} is {}, expected {what}",
                    t.data[i]
                ),
            ));
        }
        Ok(t.data.into_iter().map(|x| x as usize).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> TensorWriter {
        let mut w = TensorWriter::new();
        w.meta("format", "test-1")
            .f64("a", &[2, 3], &[1.0, -2.0, 3.5, 0.25, 1e-300, -7.0])
            .f32("b", &[2], &[0.1, 3.0])
            .f16("c", &[3], &[0.5, -1.0, 65504.0])
            .i64("d", &[2], &[-3, 1 << 40])
            .mat("m", faer::mat![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]].as_ref());
        w
    }

    #[test]
    fn what_is_written_reads_back_per_dtype() {
        let bytes = sample().to_bytes();
        let f = TensorFile::from_bytes(Path::new("x.safetensors"), &bytes).unwrap();
        assert_eq!(f.meta("format"), Some("test-1"));
        f.check_format("test-1").unwrap();
        let mut names = f.names();
        names.sort();
        assert_eq!(names, ["a", "b", "c", "d", "m"]);
        let all = [Dtype::F64, Dtype::F32, Dtype::F16, Dtype::I64];
        let a = f.tensor("a", &all, "").unwrap();
        assert_eq!(a.shape, [2, 3]);
        assert_eq!(a.data, [1.0, -2.0, 3.5, 0.25, 1e-300, -7.0]);
        // F32 and F16 round to their nearest value: 0.1 → 0.100000001490116…, halves exact.
        let b = f.tensor("b", &all, "").unwrap().data;
        assert_eq!(b, [0.1f32 as f64, 3.0]);
        assert_eq!(f.tensor("c", &all, "").unwrap().data, [0.5, -1.0, 65504.0]);
        assert_eq!(
            f.tensor("d", &all, "").unwrap().data,
            [-3.0, (1u64 << 40) as f64]
        );
        // Row-major: row 0 first.
        let m = f.tensor("m", &all, "").unwrap();
        assert_eq!(
            (m.shape, m.data),
            (vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
        );
    }

    #[test]
    fn errors_name_the_file_the_tensor_and_what_was_expected() {
        let mut w = sample();
        w.f64("nan", &[3], &[0.0, 1.0, f64::NAN])
            .i64("idx", &[3], &[0, 4, 2]);
        let bytes = w.to_bytes();
        let f = TensorFile::from_bytes(Path::new("dir/m.safetensors"), &bytes).unwrap();
        let msg = |e: TensorError| e.to_string();
        let e = msg(f
            .tensor("zz", &[Dtype::F64], " (is it a model?)")
            .unwrap_err());
        assert_eq!(e, "dir/m.safetensors: missing tensor `zz` (is it a model?)");
        let e = msg(f.tensor("d", &[Dtype::F32, Dtype::F16], "").unwrap_err());
        assert_eq!(
            e,
            "dir/m.safetensors: tensor `d` is I64, expected F32 or F16"
        );
        let e = msg(f.tensor("nan", &[Dtype::F64], "").unwrap_err());
        assert_eq!(e, "dir/m.safetensors: tensor `nan` entry 2 is not finite");
        let e = msg(f
            .tensor_shaped("a", &[3, 2], &[Dtype::F64], "expected")
            .unwrap_err());
        assert_eq!(
            e,
            "dir/m.safetensors: tensor `a` has shape [2, 3], expected [3, 2]"
        );
        let e = msg(f.tensor_of_rank("a", 1, &[Dtype::F64], "").unwrap_err());
        assert!(
            e.ends_with("tensor `a` has shape [2, 3], expected 1 dimensions"),
            "{e}"
        );
        let e = msg(f.indices("idx", 4, "an index below 4", "").unwrap_err());
        assert_eq!(
            e,
            "dir/m.safetensors: tensor `idx` entry 1 is 4, expected an index below 4"
        );
        assert_eq!(f.indices("idx", 5, "", "").unwrap(), [0, 4, 2]);
        let e = msg(f.check_format("other-1").unwrap_err());
        assert_eq!(
            e,
            "dir/m.safetensors: format is `test-1`, expected `other-1`"
        );
        let e = msg(f.require_meta("config").unwrap_err());
        assert_eq!(e, "dir/m.safetensors: metadata has no `config` entry");
        match f.tensor("zz", &[Dtype::F64], "").unwrap_err() {
            TensorError::Format { tensor, .. } => assert_eq!(tensor.as_deref(), Some("zz")),
            e => panic!("{e}"),
        }
    }

    #[test]
    fn a_cut_or_foreign_file_is_refused_by_name() {
        let bytes = sample().to_bytes();
        for cut in [0, 7, 8, 20, bytes.len() - 1] {
            let e = TensorFile::from_bytes(Path::new("cut.st"), &bytes[..cut])
                .err()
                .expect("a cut file is refused")
                .to_string();
            assert!(
                e.starts_with("cut.st: not a safetensors file"),
                "{cut}: {e}"
            );
        }
        let e = TensorFile::open(Path::new("/nonexistent/x.safetensors"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.starts_with("/nonexistent/x.safetensors: "), "{e}");
    }

    #[test]
    fn the_write_is_atomic_and_replaces_the_file_whole() {
        let dir = std::env::temp_dir().join(format!("sf-tensors-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.safetensors");
        std::fs::write(&path, b"old contents").unwrap();
        sample().write(&path).unwrap();
        let f = TensorFile::open(&path).unwrap();
        assert_eq!(f.len(), 5);
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(left.len(), 1, "only the written file is left");
        // A folder that does not exist: an I/O error naming the file, nothing written.
        let bad = dir.join("no/such/t.safetensors");
        let e = sample().write(&bad).unwrap_err();
        assert!(matches!(e, TensorError::Io { .. }) && e.path() == bad);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
