//! PyTorch `.pth` checkpoints read directly, without Python (layout: `SPEC.md` §6 of
//! `../shared/models/ulrssm`).
//!
//! A `.pth` file is a ZIP archive holding `<top>/data.pkl` (a pickle of the state dict) and one
//! member `<top>/data/<key>` per tensor storage (raw little-endian values). This module has:
//! - a ZIP reader for stored (method 0) and deflated (method 8) members, sizes taken from the
//!   central directory (the local headers of torch's writer carry zeros);
//! - a small pickle virtual machine for protocols 2–5 that knows exactly the globals a state
//!   dict uses (`collections.OrderedDict`, `torch._utils._rebuild_tensor_v2`, `torch.*Storage`)
//!   and refuses anything else, so no code from a file is ever "run";
//! - [`Checkpoint::open`], which returns every tensor as f32 by its dotted name.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

/// Errors reading a checkpoint: each names the file and what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a PyTorch checkpoint: {what}")]
    NotCheckpoint { path: PathBuf, what: String },
    #[error("{path}: corrupt checkpoint: {what}")]
    Corrupt { path: PathBuf, what: String },
    #[error("{path}: unexpected checkpoint contents: {what}")]
    Unexpected { path: PathBuf, what: String },
}

/// One tensor of a checkpoint, converted to f32, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// The tensors of a `.pth` state dict by dotted name (`blocks.0.mlp.miniMLP_linear_000.weight`).
#[derive(Clone, Debug)]
pub struct Checkpoint {
    pub path: PathBuf,
    /// Name → tensor. Nested dicts are flattened with `.` (`networks.feature_extractor.x`).
    pub tensors: BTreeMap<String, Tensor>,
}

impl Checkpoint {
    /// Reads a `.pth` file.
    pub fn open(path: &Path) -> Result<Checkpoint, CheckpointError> {
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(path, &bytes)
    }

    /// Parses the bytes of a `.pth` file (`path` only names it in errors).
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Checkpoint, CheckpointError> {
        let zip = Zip::parse(bytes).map_err(|what| {
            if bytes.len() < 4 || &bytes[..4] != b"PK\x03\x04" {
                CheckpointError::NotCheckpoint { path: path.to_path_buf(), what: format!("{what} (a .pth file is a ZIP archive written by torch.save; legacy pre-1.6 pickles are not supported)") }
            } else {
                CheckpointError::Corrupt { path: path.to_path_buf(), what }
            }
        })?;
        let corrupt = |what: String| CheckpointError::Corrupt {
            path: path.to_path_buf(),
            what,
        };
        let pkl_name = zip
            .entries
            .iter()
            .map(|e| e.name.as_str())
            .find(|n| n.ends_with("/data.pkl") || *n == "data.pkl")
            .ok_or_else(|| CheckpointError::NotCheckpoint {
                path: path.to_path_buf(),
                what: "the archive has no data.pkl member".into(),
            })?
            .to_string();
        let prefix = pkl_name.strip_suffix("data.pkl").unwrap_or("").to_string();
        let pkl = zip.read(bytes, &pkl_name).map_err(corrupt)?;
        let root = Unpickler::new(&pkl)
            .run()
            .map_err(|what| corrupt(format!("{pkl_name}: {what}")))?;
        let mut tensors = BTreeMap::new();
        let mut storages: BTreeMap<String, Vec<u8>> = BTreeMap::new();
        flatten(&root, String::new(), &mut |name, t| {
            let member = format!("{prefix}data/{}", t.storage.key);
            if !storages.contains_key(&t.storage.key) {
                let raw = zip.read(bytes, &member)?;
                storages.insert(t.storage.key.clone(), raw);
            }
            let raw = &storages[&t.storage.key];
            let tensor = t
                .materialize(raw)
                .map_err(|e| format!("tensor {name}: {e}"))?;
            tensors.insert(name, tensor);
            Ok(())
        })
        .map_err(corrupt)?;
        if tensors.is_empty() {
            return Err(CheckpointError::Unexpected {
                path: path.to_path_buf(),
                what: "no tensors in the pickle".into(),
            });
        }
        Ok(Checkpoint {
            path: path.to_path_buf(),
            tensors,
        })
    }

    /// The tensors under `prefix.` with the prefix removed (all of them for `""`).
    pub fn sub(&self, prefix: &str) -> BTreeMap<String, &Tensor> {
        let p = if prefix.is_empty() {
            String::new()
        } else {
            format!("{prefix}.")
        };
        self.tensors
            .iter()
            .filter_map(|(k, v)| k.strip_prefix(&p).map(|s| (s.to_string(), v)))
            .collect()
    }
}

// ---------------------------------------------------------------------------------------------
// ZIP

struct ZipEntry {
    name: String,
    method: u16,
    compressed: usize,
    size: usize,
    local_offset: usize,
}

struct Zip {
    entries: Vec<ZipEntry>,
}

fn le16(b: &[u8], at: usize) -> Result<u16, String> {
    b.get(at..at + 2)
        .map(|s| u16::from_le_bytes([s[0], s[1]]))
        .ok_or_else(|| format!("truncated at byte {at}"))
}

fn le32(b: &[u8], at: usize) -> Result<u32, String> {
    b.get(at..at + 4)
        .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
        .ok_or_else(|| format!("truncated at byte {at}"))
}

impl Zip {
    fn parse(b: &[u8]) -> Result<Zip, String> {
        // End of central directory: the last 22 bytes plus an optional comment (≤ 65535 bytes).
        if b.len() < 22 {
            return Err(format!("{} bytes is too short for a ZIP archive", b.len()));
        }
        let lo = b.len().saturating_sub(22 + 65535);
        let eocd = (lo..=b.len() - 22)
            .rev()
            .find(|&i| &b[i..i + 4] == b"PK\x05\x06")
            .ok_or("no ZIP end-of-central-directory record")?;
        let count = le16(b, eocd + 10)? as usize;
        let cd_offset = le32(b, eocd + 16)? as usize;
        if count == 0xffff || cd_offset == 0xffff_ffff {
            return Err("ZIP64 archives are not supported".into());
        }
        let mut entries = Vec::with_capacity(count);
        let mut at = cd_offset;
        for i in 0..count {
            if le32(b, at)? != 0x0201_4b50 {
                return Err(format!(
                    "central directory entry {i} at byte {at} has a bad signature"
                ));
            }
            let method = le16(b, at + 10)?;
            let compressed = le32(b, at + 20)? as usize;
            let size = le32(b, at + 24)? as usize;
            let name_len = le16(b, at + 28)? as usize;
            let extra_len = le16(b, at + 30)? as usize;
            let comment_len = le16(b, at + 32)? as usize;
            let local_offset = le32(b, at + 42)? as usize;
            let name = b
                .get(at + 46..at + 46 + name_len)
                .ok_or_else(|| format!("central directory entry {i} truncated"))?;
            let name = String::from_utf8_lossy(name).into_owned();
            entries.push(ZipEntry {
                name,
                method,
                compressed,
                size,
                local_offset,
            });
            at += 46 + name_len + extra_len + comment_len;
        }
        Ok(Zip { entries })
    }

    fn read(&self, b: &[u8], name: &str) -> Result<Vec<u8>, String> {
        let e = self
            .entries
            .iter()
            .find(|e| e.name == name)
            .ok_or_else(|| format!("member {name} is missing"))?;
        let at = e.local_offset;
        if le32(b, at)? != 0x0403_4b50 {
            return Err(format!(
                "member {name}: bad local header signature at byte {at}"
            ));
        }
        let start = at + 30 + le16(b, at + 26)? as usize + le16(b, at + 28)? as usize;
        let data = b.get(start..start + e.compressed).ok_or_else(|| {
            format!(
                "member {name}: its {} bytes run past the end of the file",
                e.compressed
            )
        })?;
        match e.method {
            0 => Ok(data.to_vec()),
            8 => {
                // Deflate expands at most 1032:1; the directory's size is the cap of the output.
                if e.size as u128 > MAX_DEFLATE_RATIO * e.compressed as u128 + 1024 {
                    return Err(format!("member {name}: {} bytes claimed from {} compressed (deflate expands at most 1032:1)", e.size, e.compressed));
                }
                let mut out = Vec::with_capacity(e.size);
                flate2::read::DeflateDecoder::new(data)
                    .take(e.size as u64 + 1)
                    .read_to_end(&mut out)
                    .map_err(|err| format!("member {name}: {err}"))?;
                if out.len() != e.size {
                    return Err(format!(
                        "member {name}: inflates to {}{} bytes, the directory says {}",
                        out.len().min(e.size + 1),
                        if out.len() > e.size { "+" } else { "" },
                        e.size
                    ));
                }
                Ok(out)
            }
            m => Err(format!(
                "member {name}: compression method {m} is not supported (only stored and deflate)"
            )),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Pickle

#[derive(Clone, Copy, Debug, PartialEq)]
enum DType {
    F32,
    F64,
    F16,
    BF16,
}

impl DType {
    fn size(self) -> usize {
        match self {
            DType::F32 => 4,
            DType::F64 => 8,
            DType::F16 | DType::BF16 => 2,
        }
    }
}

#[derive(Clone, Debug)]
struct Storage {
    key: String,
    dtype: DType,
    numel: usize,
}

#[derive(Clone, Debug)]
struct TensorRef {
    storage: Storage,
    offset: usize,
    shape: Vec<usize>,
    stride: Vec<usize>,
}

impl TensorRef {
    fn materialize(&self, raw: &[u8]) -> Result<Tensor, String> {
        let es = self.storage.dtype.size();
        if self
            .storage
            .numel
            .checked_mul(es)
            .is_none_or(|b| raw.len() < b)
        {
            return Err(format!(
                "storage {} holds {} bytes, {} elements of {} bytes were declared",
                self.storage.key,
                raw.len(),
                self.storage.numel,
                es
            ));
        }
        // A saved tensor has no more elements than its storage (nothing is allocated before).
        let numel = self
            .shape
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .filter(|&n| n <= self.storage.numel)
            .ok_or_else(|| {
                format!(
                    "shape {:?} has more elements than its storage's {}",
                    self.shape, self.storage.numel
                )
            })?;
        let mut data = Vec::with_capacity(numel);
        let mut idx = vec![0usize; self.shape.len()];
        for _ in 0..numel {
            let lin = self.offset
                + idx
                    .iter()
                    .zip(&self.stride)
                    .map(|(i, s)| i * s)
                    .sum::<usize>();
            if lin >= self.storage.numel {
                return Err(format!(
                    "element {lin} is outside its storage of {} elements",
                    self.storage.numel
                ));
            }
            let b = &raw[lin * es..(lin + 1) * es];
            data.push(match self.storage.dtype {
                DType::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                DType::F64 => {
                    f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32
                }
                DType::F16 => half::f16::from_le_bytes([b[0], b[1]]).to_f32(),
                DType::BF16 => half::bf16::from_le_bytes([b[0], b[1]]).to_f32(),
            });
            for d in (0..idx.len()).rev() {
                idx[d] += 1;
                if idx[d] < self.shape[d] {
                    break;
                }
                idx[d] = 0;
            }
        }
        if data.iter().any(|v| !v.is_finite()) {
            return Err("holds NaN or infinite values".into());
        }
        Ok(Tensor {
            shape: self.shape.clone(),
            data,
        })
    }
}

#[derive(Clone, Debug)]
enum Value {
    None,
    Bool,
    Int(i64),
    Float,
    Str(String),
    Tuple(Vec<Value>),
    List(Vec<Value>),
    Dict(Vec<(Value, Value)>),
    Global(String, String),
    Storage(Storage),
    Tensor(TensorRef),
    Mark,
}

fn flatten(
    v: &Value,
    prefix: String,
    f: &mut dyn FnMut(String, &TensorRef) -> Result<(), String>,
) -> Result<(), String> {
    match v {
        Value::Dict(items) => {
            for (k, val) in items {
                let key = match k {
                    Value::Str(s) => s.clone(),
                    Value::Int(i) => i.to_string(),
                    other => return Err(format!("dict key {other:?} is not a string")),
                };
                let name = if prefix.is_empty() {
                    key
                } else {
                    format!("{prefix}.{key}")
                };
                flatten(val, name, f)?;
            }
            Ok(())
        }
        Value::Tensor(t) => f(prefix, t),
        _ => Ok(()), // numbers, strings, metadata: not tensors
    }
}

// The bound on nesting keeps every recursive walk (clone, drop, flatten) off the end of the
// stack; the one on values keeps memo fetches from inflating a small pickle.
use crate::util::limits::{
    MAX_DEFLATE_RATIO, MAX_PICKLE_DEPTH, PICKLE_VALUES_BASE, PICKLE_VALUES_PER_BYTE,
};

/// A value on the unpickler's stack (or in its memo) with its nesting depth and its size in
/// values, tracked in O(1) per opcode.
struct Entry {
    v: Value,
    depth: u32,
    weight: usize,
}

struct Unpickler<'a> {
    b: &'a [u8],
    at: usize,
    stack: Vec<Entry>,
    memo: BTreeMap<u32, (Value, u32, usize)>,
    /// Values the pickle may still create: memo fetches copy, so a small pickle could
    /// otherwise inflate without bound (4 per byte of pickle, plus 65,536).
    budget: usize,
}

impl<'a> Unpickler<'a> {
    fn new(b: &'a [u8]) -> Self {
        Self {
            b,
            at: 0,
            stack: Vec::new(),
            memo: BTreeMap::new(),
            budget: PICKLE_VALUES_PER_BYTE * b.len() + PICKLE_VALUES_BASE,
        }
    }

    fn spend(&mut self, weight: usize) -> Result<(), String> {
        self.budget = self.budget.checked_sub(weight).ok_or_else(|| format!("the pickle builds more than {} values (at byte {}); a state dict of this size builds far fewer", PICKLE_VALUES_PER_BYTE * self.b.len() + PICKLE_VALUES_BASE, self.at))?;
        Ok(())
    }

    /// Pushes a new value of `depth` built from `weight` values already counted, plus itself.
    fn push_built(&mut self, v: Value, depth: u32, weight: usize) -> Result<(), String> {
        if depth > MAX_PICKLE_DEPTH {
            return Err(format!(
                "the pickle nests containers deeper than {MAX_PICKLE_DEPTH} levels at byte {}",
                self.at
            ));
        }
        self.spend(1)?;
        self.stack.push(Entry {
            v,
            depth,
            weight: weight + 1,
        });
        Ok(())
    }

    /// Pushes a leaf value.
    fn push(&mut self, v: Value) -> Result<(), String> {
        self.push_built(v, 0, 0)
    }

    /// A container of `items`: its depth and weight.
    fn built_from(items: &[Entry]) -> (u32, usize) {
        (
            1 + items.iter().map(|e| e.depth).max().unwrap_or(0),
            items.iter().map(|e| e.weight).sum(),
        )
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let s = self
            .b
            .get(self.at..self.at.saturating_add(n))
            .ok_or_else(|| format!("pickle truncated at byte {}", self.at))?;
        self.at += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, String> {
        let s = self.take(2)?;
        Ok(u16::from_le_bytes([s[0], s[1]]))
    }
    fn u32(&mut self) -> Result<u32, String> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn line(&mut self) -> Result<String, String> {
        let rest = &self.b[self.at.min(self.b.len())..];
        let n = rest
            .iter()
            .position(|&c| c == b'\n')
            .ok_or("unterminated text line in pickle")?;
        let s = String::from_utf8_lossy(&rest[..n]).into_owned();
        self.at += n + 1;
        Ok(s)
    }
    fn pop_entry(&mut self) -> Result<Entry, String> {
        self.stack
            .pop()
            .ok_or_else(|| format!("pickle stack underflow at byte {}", self.at))
    }
    fn pop(&mut self) -> Result<Value, String> {
        Ok(self.pop_entry()?.v)
    }
    fn pop_mark(&mut self) -> Result<Vec<Entry>, String> {
        let m = self
            .stack
            .iter()
            .rposition(|e| matches!(e.v, Value::Mark))
            .ok_or("pickle MARK missing")?;
        let items = self.stack.split_off(m + 1);
        self.stack.pop();
        Ok(items)
    }
    /// Adds `children` to the container on top of the stack through `add`.
    fn extend_top(
        &mut self,
        children: Vec<Entry>,
        add: impl FnOnce(&mut Value, Vec<Value>) -> Result<(), String>,
    ) -> Result<(), String> {
        let (depth, weight) = Self::built_from(&children);
        let top = self
            .stack
            .last_mut()
            .ok_or_else(|| "pickle stack empty".to_string())?;
        top.depth = top.depth.max(depth);
        top.weight += weight;
        if top.depth > MAX_PICKLE_DEPTH {
            return Err(format!(
                "the pickle nests containers deeper than {MAX_PICKLE_DEPTH} levels at byte {}",
                self.at
            ));
        }
        add(&mut top.v, children.into_iter().map(|e| e.v).collect())
    }
    fn memo_put(&mut self, i: u32) -> Result<(), String> {
        let top = self.stack.last().ok_or("memo put on an empty stack")?;
        let (v, depth, weight) = (top.v.clone(), top.depth, top.weight);
        self.spend(weight)?;
        self.memo.insert(i, (v, depth, weight));
        Ok(())
    }
    fn memo_get(&mut self, i: u32, pos: usize) -> Result<(), String> {
        let (v, depth, weight) = self
            .memo
            .get(&i)
            .map(|(v, d, w)| (v.clone(), *d, *w))
            .ok_or_else(|| format!("memo {i} missing at byte {pos}"))?;
        self.spend(weight)?;
        self.stack.push(Entry { v, depth, weight });
        Ok(())
    }
    fn str_of(&mut self, n: usize) -> Result<Value, String> {
        let s = self.take(n)?;
        Ok(Value::Str(String::from_utf8_lossy(s).into_owned()))
    }

    fn run(mut self) -> Result<Value, String> {
        loop {
            let pos = self.at;
            let op = self.u8()?;
            match op {
                0x80 => {
                    self.u8()?; // PROTO
                }
                0x95 => {
                    self.take(8)?; // FRAME
                }
                b'}' => self.push(Value::Dict(Vec::new()))?,
                b']' => self.push(Value::List(Vec::new()))?,
                b')' => self.push(Value::Tuple(Vec::new()))?,
                b'(' => self.push(Value::Mark)?,
                b'N' => self.push(Value::None)?,
                0x88 => self.push(Value::Bool)?,
                0x89 => self.push(Value::Bool)?,
                b'K' => {
                    let v = self.u8()? as i64;
                    self.push(Value::Int(v))?;
                }
                b'M' => {
                    let v = self.u16()? as i64;
                    self.push(Value::Int(v))?;
                }
                b'J' => {
                    let v = self.u32()? as i32 as i64;
                    self.push(Value::Int(v))?;
                }
                0x8a => {
                    // LONG1: little-endian two's complement of n bytes
                    let n = self.u8()? as usize;
                    let s = self.take(n)?;
                    if n > 8 {
                        return Err(format!("integer of {n} bytes at byte {pos}"));
                    }
                    let mut v: i64 = 0;
                    for (i, &c) in s.iter().enumerate() {
                        v |= (c as i64) << (8 * i);
                    }
                    if n > 0 && n < 8 && s[n - 1] & 0x80 != 0 {
                        v -= 1i64 << (8 * n);
                    }
                    self.push(Value::Int(v))?;
                }
                b'G' => {
                    self.take(8)?;
                    self.push(Value::Float)?;
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    let v = self.str_of(n)?;
                    self.push(v)?;
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let v = self.str_of(n)?;
                    self.push(v)?;
                }
                b'U' => {
                    let n = self.u8()? as usize;
                    let v = self.str_of(n)?;
                    self.push(v)?;
                }
                b'T' => {
                    let n = self.u32()? as usize;
                    let v = self.str_of(n)?;
                    self.push(v)?;
                }
                b't' => {
                    let items = self.pop_mark()?;
                    let (depth, weight) = Self::built_from(&items);
                    self.push_built(
                        Value::Tuple(items.into_iter().map(|e| e.v).collect()),
                        depth,
                        weight,
                    )?;
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < n {
                        return Err(format!("pickle stack underflow at byte {pos}"));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    let (depth, weight) = Self::built_from(&items);
                    self.push_built(
                        Value::Tuple(items.into_iter().map(|e| e.v).collect()),
                        depth,
                        weight,
                    )?;
                }
                b'q' => {
                    let i = self.u8()? as u32;
                    self.memo_put(i)?;
                }
                b'r' => {
                    let i = self.u32()?;
                    self.memo_put(i)?;
                }
                0x94 => {
                    let i = self.memo.len() as u32;
                    self.memo_put(i)?;
                }
                b'h' => {
                    let i = self.u8()? as u32;
                    self.memo_get(i, pos)?;
                }
                b'j' => {
                    let i = self.u32()?;
                    self.memo_get(i, pos)?;
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    self.push(Value::Global(module, name))?;
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (module, name) {
                        (Value::Str(m), Value::Str(n)) => self.push(Value::Global(m, n))?,
                        _ => return Err(format!("STACK_GLOBAL without two strings at byte {pos}")),
                    }
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let st = storage_from_pid(&pid).map_err(|e| format!("{e} (byte {pos})"))?;
                    self.push(Value::Storage(st))?;
                }
                // REDUCE, NEWOBJ (cls.__new__(cls, *args)): only the calls a state dict makes.
                b'R' | 0x81 => {
                    let args = self.pop_entry()?;
                    let f = self.pop()?;
                    let v = reduce(&f, args.v).map_err(|e| format!("{e} (byte {pos})"))?;
                    self.push_built(v, args.depth + 1, args.weight)?;
                }
                b'b' => {
                    // BUILD: state for an OrderedDict (its _metadata) is ignored.
                    self.pop()?;
                }
                b's' | b'u' => {
                    let items = if op == b's' {
                        let v = self.pop_entry()?;
                        let k = self.pop_entry()?;
                        vec![k, v]
                    } else {
                        self.pop_mark()?
                    };
                    if items.len() % 2 != 0 {
                        return Err(format!("SETITEMS with an odd count at byte {pos}"));
                    }
                    self.extend_top(items, |top, items| match top {
                        Value::Dict(d) => {
                            let mut it = items.into_iter();
                            while let (Some(k), Some(v)) = (it.next(), it.next()) {
                                d.push((k, v));
                            }
                            Ok(())
                        }
                        _ => Err(format!("SETITEM(S) on a non-dict at byte {pos}")),
                    })?;
                }
                b'a' | b'e' => {
                    let items = if op == b'a' {
                        vec![self.pop_entry()?]
                    } else {
                        self.pop_mark()?
                    };
                    self.extend_top(items, |top, items| match top {
                        Value::List(l) => {
                            l.extend(items);
                            Ok(())
                        }
                        _ => Err(format!("APPEND(S) on a non-list at byte {pos}")),
                    })?;
                }
                b'.' => return self.pop(),
                other => {
                    return Err(format!(
                        "pickle opcode 0x{other:02x} at byte {pos} is not one a state dict uses"
                    ))
                }
            }
        }
    }
}

fn storage_from_pid(pid: &Value) -> Result<Storage, String> {
    let Value::Tuple(t) = pid else {
        return Err("persistent id is not a tuple".into());
    };
    match t.as_slice() {
        [Value::Str(tag), Value::Global(module, name), Value::Str(key), _location, Value::Int(numel)]
            if tag == "storage" =>
        {
            if module != "torch" {
                return Err(format!(
                    "storage type {module}.{name} is not a torch storage"
                ));
            }
            let dtype = match name.as_str() {
                "FloatStorage" => DType::F32,
                "DoubleStorage" => DType::F64,
                "HalfStorage" => DType::F16,
                "BFloat16Storage" => DType::BF16,
                other => {
                    return Err(format!(
                        "storage type torch.{other} is not a floating-point storage"
                    ))
                }
            };
            Ok(Storage {
                key: key.clone(),
                dtype,
                numel: *numel as usize,
            })
        }
        _ => Err("persistent id is not ('storage', type, key, location, numel)".into()),
    }
}

fn ints(v: &Value, what: &str) -> Result<Vec<usize>, String> {
    match v {
        Value::Tuple(items) | Value::List(items) => items
            .iter()
            .map(|x| match x {
                Value::Int(i) if *i >= 0 => Ok(*i as usize),
                _ => Err(format!("{what} holds a non-integer")),
            })
            .collect(),
        _ => Err(format!("{what} is not a tuple")),
    }
}

fn reduce(f: &Value, args: Value) -> Result<Value, String> {
    let Value::Global(module, name) = f else {
        return Err("REDUCE of a non-global".into());
    };
    match (module.as_str(), name.as_str()) {
        ("collections", "OrderedDict") | ("builtins", "dict") => Ok(Value::Dict(Vec::new())),
        ("torch._utils", "_rebuild_tensor_v2") | ("torch._utils", "_rebuild_tensor") => {
            let Value::Tuple(a) = args else {
                return Err("_rebuild_tensor_v2 arguments are not a tuple".into());
            };
            let (Some(Value::Storage(st)), Some(Value::Int(offset)), Some(size), Some(stride)) =
                (a.first(), a.get(1), a.get(2), a.get(3))
            else {
                return Err(
                    "_rebuild_tensor_v2 arguments are not (storage, offset, size, stride, ...)"
                        .into(),
                );
            };
            let shape = ints(size, "tensor size")?;
            let stride = ints(stride, "tensor stride")?;
            if shape.len() != stride.len() {
                return Err("tensor size and stride differ in length".into());
            }
            Ok(Value::Tensor(TensorRef {
                storage: st.clone(),
                offset: *offset as usize,
                shape,
                stride,
            }))
        }
        ("torch", "Size") => Ok(args),
        (m, n) => Err(format!(
            "the pickle calls {m}.{n}, which a plain state dict never does; refusing to go on"
        )),
    }
}
