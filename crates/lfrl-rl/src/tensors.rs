//! Named tensors in safetensors files: the one layer that writes and reads them, for model files
//! ([`ModelFile`](crate::ModelFile)) and training states ([`TrainState`](crate::TrainState)).
//!
//! [`TensorWriter`] collects named, typed tensors and string metadata and writes them as one
//! safetensors file: the header lists the tensors by name (sorted, after `__metadata__`), the
//! data section holds them in the order they were added. [`TensorReader`] parses such a file
//! (refusing a key given twice, which the safetensors parser would silently keep the last of)
//! and hands out tensors by name with their dtype and shape checked, so an error names the
//! entry that is missing or mis-shaped. [`Persist`] is what a part of the state implements to
//! be written under a name prefix and read back.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::str::FromStr;

use safetensors::{Dtype, SafeTensors};
use serde::Deserialize;

/// Something saved as named entries (tensors and metadata) under a name prefix, and read back.
pub(crate) trait Persist: Sized {
    /// What reading needs to know besides the file: layer sizes, an input count, ..
    type Shape: ?Sized;

    /// Add the entries of `self` to `out`, their names starting with `prefix`.
    fn save<'a>(&'a self, prefix: &str, out: &mut TensorWriter<'a>);

    /// Read back what [`Persist::save`] wrote under `prefix`, checking it fits `shape`.
    fn load(prefix: &str, file: &TensorReader<'_>, shape: &Self::Shape) -> Result<Self, TensorError>;
}

/// Why a tensor or an entry could not be read.
#[derive(Debug)]
pub(crate) enum TensorError {
    /// No tensor of that name.
    Missing(String),
    /// A tensor of another dtype.
    Dtype { name: String, found: Dtype, expected: Dtype },
    /// A tensor of another shape; `expected` in words (`[64, 28]`, `[n]`).
    Shape { name: String, found: Vec<usize>, expected: String },
    /// Anything else (a metadata entry missing or not a number, inconsistent values).
    Invalid(String),
}

impl std::fmt::Display for TensorError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TensorError::Missing(name) => write!(f, "missing tensor {name}"),
            TensorError::Dtype { name, found, expected } => write!(f, "{name} has dtype {found}, expected {expected}"),
            TensorError::Shape { name, found, expected } => {
                write!(f, "{name} has shape {found:?}, expected {expected}")
            }
            TensorError::Invalid(reason) => f.write_str(reason),
        }
    }
}

impl From<TensorError> for String {
    fn from(error: TensorError) -> String {
        error.to_string()
    }
}

impl From<String> for TensorError {
    fn from(reason: String) -> TensorError {
        TensorError::Invalid(reason)
    }
}

/// The values of one tensor to write, borrowed where the caller has them.
enum Values<'a> {
    F32(Cow<'a, [f32]>),
    F64(Cow<'a, [f64]>),
    U32(Cow<'a, [u32]>),
    U8(Cow<'a, [u8]>),
}

impl Values<'_> {
    fn dtype(&self) -> &'static str {
        match self {
            Values::F32(_) => "F32",
            Values::F64(_) => "F64",
            Values::U32(_) => "U32",
            Values::U8(_) => "U8",
        }
    }

    fn byte_len(&self) -> usize {
        match self {
            Values::F32(v) => 4 * v.len(),
            Values::F64(v) => 8 * v.len(),
            Values::U32(v) => 4 * v.len(),
            Values::U8(v) => v.len(),
        }
    }

    /// The little-endian bytes, appended to `out`.
    fn write(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        /// Values converted a chunk at a time, so a large tensor needs no second copy.
        fn chunked<T: Copy, const N: usize>(
            values: &[T],
            out: &mut impl std::io::Write,
            le: impl Fn(T) -> [u8; N],
        ) -> std::io::Result<()> {
            let mut buffer = Vec::with_capacity(N * 4096);
            for chunk in values.chunks(4096) {
                buffer.clear();
                buffer.extend(chunk.iter().flat_map(|&v| le(v)));
                out.write_all(&buffer)?;
            }
            Ok(())
        }
        match self {
            Values::F32(v) => chunked(v, out, f32::to_le_bytes),
            Values::F64(v) => chunked(v, out, f64::to_le_bytes),
            Values::U32(v) => chunked(v, out, u32::to_le_bytes),
            Values::U8(v) => out.write_all(v),
        }
    }
}

/// Collects named tensors and metadata entries, then writes them as one safetensors file.
#[derive(Default)]
pub(crate) struct TensorWriter<'a> {
    metadata: BTreeMap<String, String>,
    tensors: Vec<(String, Vec<usize>, Values<'a>)>,
}

impl<'a> TensorWriter<'a> {
    /// An empty file.
    pub fn new() -> TensorWriter<'a> {
        TensorWriter::default()
    }

    /// A metadata entry (replacing one of the same key).
    pub fn meta(&mut self, key: impl Into<String>, value: impl Into<String>) {
        self.metadata.insert(key.into(), value.into());
    }

    /// Every metadata entry of `entries`.
    pub fn meta_entries(&mut self, entries: impl IntoIterator<Item = (String, String)>) {
        self.metadata.extend(entries);
    }

    /// An f32 tensor of `shape`.
    pub fn f32(&mut self, name: impl Into<String>, shape: Vec<usize>, values: impl Into<Cow<'a, [f32]>>) {
        self.push(name.into(), shape, Values::F32(values.into()));
    }

    /// A one-dimensional f32 tensor.
    pub fn f32_vec(&mut self, name: impl Into<String>, values: impl Into<Cow<'a, [f32]>>) {
        let values = values.into();
        self.push(name.into(), vec![values.len()], Values::F32(values));
    }

    /// An f32 scalar (shape `[]`).
    pub fn f32_scalar(&mut self, name: impl Into<String>, value: f32) {
        self.push(name.into(), Vec::new(), Values::F32(Cow::Owned(vec![value])));
    }

    /// A one-dimensional f64 tensor.
    pub fn f64_vec(&mut self, name: impl Into<String>, values: impl Into<Cow<'a, [f64]>>) {
        let values = values.into();
        self.push(name.into(), vec![values.len()], Values::F64(values));
    }

    /// An f64 scalar (shape `[]`).
    pub fn f64_scalar(&mut self, name: impl Into<String>, value: f64) {
        self.push(name.into(), Vec::new(), Values::F64(Cow::Owned(vec![value])));
    }

    /// A one-dimensional u32 tensor.
    pub fn u32_vec(&mut self, name: impl Into<String>, values: impl Into<Cow<'a, [u32]>>) {
        let values = values.into();
        self.push(name.into(), vec![values.len()], Values::U32(values));
    }

    /// A one-dimensional u8 tensor (bytes: a seed, an embedded file).
    pub fn bytes(&mut self, name: impl Into<String>, values: impl Into<Cow<'a, [u8]>>) {
        let values = values.into();
        self.push(name.into(), vec![values.len()], Values::U8(values));
    }

    fn push(&mut self, name: String, shape: Vec<usize>, values: Values<'a>) {
        self.tensors.push((name, shape, values));
    }

    /// The JSON header, padded with spaces to a multiple of 8 bytes: `{"__metadata__": {..},
    /// "layers.0.bias": {"data_offsets": [..], "dtype": "F32", "shape": [..]}, ..}`, tensors
    /// sorted by name, their offsets in the order they were added.
    pub fn header(&self) -> Result<Vec<u8>, String> {
        let mut header = serde_json::Map::new();
        header.insert("__metadata__".to_string(), serde_json::to_value(&self.metadata).map_err(|e| e.to_string())?);
        let mut offset = 0usize;
        let mut entries = BTreeMap::new();
        for (name, shape, values) in &self.tensors {
            let end = offset + values.byte_len();
            let entry = serde_json::json!({ "dtype": values.dtype(), "shape": shape, "data_offsets": [offset, end] });
            entries.insert(name.clone(), entry);
            offset = end;
        }
        header.extend(entries);
        let mut header = serde_json::to_string(&header).map_err(|e| e.to_string())?.into_bytes();
        header.resize(header.len().next_multiple_of(8), b' ');
        Ok(header)
    }

    /// SHA-256 of the data section (every tensor's bytes, in the order written), lower-case
    /// hex: a checksum to put in the metadata before [`TensorWriter::header`].
    pub fn data_sha256(&self) -> String {
        /// `std::io::Write` into a hasher (sha2 0.11's hashers have no such impl).
        struct Hashing(sha2::Sha256);
        impl std::io::Write for Hashing {
            fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
                sha2::Digest::update(&mut self.0, bytes);
                Ok(bytes.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let mut hasher = Hashing(sha2::Digest::new());
        for (_, _, values) in &self.tensors {
            values.write(&mut hasher).expect("hashing does not fail");
        }
        hex(&sha2::Digest::finalize(hasher.0))
    }

    /// Bytes of the data section.
    pub fn data_len(&self) -> usize {
        self.tensors.iter().map(|(_, _, values)| values.byte_len()).sum()
    }

    /// Write the file, its `header` ([`TensorWriter::header`]) first, to `out`.
    pub fn write(&self, header: &[u8], out: &mut impl std::io::Write) -> std::io::Result<()> {
        out.write_all(&(header.len() as u64).to_le_bytes())?;
        out.write_all(header)?;
        for (_, _, values) in &self.tensors {
            values.write(out)?;
        }
        Ok(())
    }

    /// The whole file in memory.
    pub fn to_bytes(&self, header: &[u8]) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(8 + header.len() + self.data_len());
        self.write(header, &mut bytes).expect("writing to memory does not fail");
        bytes
    }
}

/// A parsed safetensors file: typed, shape-checked tensors and metadata entries by name.
pub(crate) struct TensorReader<'a> {
    file: SafeTensors<'a>,
    metadata: HashMap<String, String>,
}

impl<'a> TensorReader<'a> {
    /// Parse `bytes`, or say in a user's words why they are not a safetensors file (text, a
    /// truncated file, a key given twice, ..).
    pub fn parse(bytes: &'a [u8]) -> Result<TensorReader<'a>, String> {
        if bytes.is_empty() {
            return Err("not a valid safetensors file: the file is empty".to_string());
        }
        // The parser keeps the last of repeated keys; a file holding two is refused instead.
        if let Some(header_len) = bytes.get(..8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
            && let Some(header) = usize::try_from(header_len).ok().and_then(|n| bytes.get(8..8usize.checked_add(n)?))
        {
            scan_header(header)?;
        }
        let file = SafeTensors::deserialize(bytes).map_err(|e| not_safetensors(bytes, &e))?;
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| not_safetensors(bytes, &e))?;
        let metadata = header.metadata().clone().unwrap_or_default();
        Ok(TensorReader { file, metadata })
    }

    /// Every metadata entry.
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// The metadata entry `key`, if there is one.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.metadata.get(key).map(String::as_str)
    }

    /// The metadata entry `key`: `metadata has no `key` entry` without one.
    pub fn entry(&self, key: &str) -> Result<&str, TensorError> {
        self.get(key).ok_or_else(|| TensorError::Invalid(format!("metadata has no `{key}` entry")))
    }

    /// The metadata entry `key` as a number: `key "x" is not a number` otherwise.
    pub fn number<T: FromStr>(&self, key: &str) -> Result<T, TensorError> {
        let text = self.entry(key)?;
        text.parse().map_err(|_| TensorError::Invalid(format!("{key} {text:?} is not a number")))
    }

    /// The metadata entry `key` as a number, if there is one.
    pub fn optional_number<T: FromStr>(&self, key: &str) -> Result<Option<T>, TensorError> {
        self.get(key).is_some().then(|| self.number(key)).transpose()
    }

    /// The tensor names, sorted.
    pub fn names(&self) -> Vec<&str> {
        let mut names = self.file.names();
        names.sort_unstable();
        names
    }

    /// Whether there is a tensor `name`.
    pub fn has(&self, name: &str) -> bool {
        self.file.tensor(name).is_ok()
    }

    fn view(&self, name: &str, dtype: Dtype) -> Result<safetensors::tensor::TensorView<'_>, TensorError> {
        let view = self.file.tensor(name).map_err(|_| TensorError::Missing(name.to_string()))?;
        if view.dtype() != dtype {
            return Err(TensorError::Dtype { name: name.to_string(), found: view.dtype(), expected: dtype });
        }
        Ok(view)
    }

    /// The f32 tensor `name` with its shape, whatever the shape.
    pub fn f32_any(&self, name: &str) -> Result<(Vec<f32>, Vec<usize>), TensorError> {
        let view = self.view(name, Dtype::F32)?;
        let values = view.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes"))).collect();
        Ok((values, view.shape().to_vec()))
    }

    /// The f32 tensor `name`, which must have `shape`.
    pub fn f32(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, TensorError> {
        let (values, found) = self.f32_any(name)?;
        check_shape(name, found, shape)?;
        Ok(values)
    }

    /// The f32 scalar `name` (shape `[]`).
    pub fn f32_scalar(&self, name: &str) -> Result<f32, TensorError> {
        Ok(self.f32(name, &[])?[0])
    }

    /// The f64 tensor `name`, which must have `shape`.
    pub fn f64(&self, name: &str, shape: &[usize]) -> Result<Vec<f64>, TensorError> {
        let view = self.view(name, Dtype::F64)?;
        check_shape(name, view.shape().to_vec(), shape)?;
        Ok(view.data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes"))).collect())
    }

    /// The f64 scalar `name` (shape `[]`).
    pub fn f64_scalar(&self, name: &str) -> Result<f64, TensorError> {
        Ok(self.f64(name, &[])?[0])
    }

    /// The one-dimensional u32 tensor `name`, of `len` values if given.
    pub fn u32_vec(&self, name: &str, len: Option<usize>) -> Result<Vec<u32>, TensorError> {
        let view = self.view(name, Dtype::U32)?;
        check_vec_shape(name, view.shape(), len)?;
        Ok(view.data().chunks_exact(4).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes"))).collect())
    }

    /// The one-dimensional u8 tensor `name`, of `len` bytes if given.
    pub fn bytes(&self, name: &str, len: Option<usize>) -> Result<Vec<u8>, TensorError> {
        let view = self.view(name, Dtype::U8)?;
        check_vec_shape(name, view.shape(), len)?;
        Ok(view.data().to_vec())
    }
}

fn check_shape(name: &str, found: Vec<usize>, expected: &[usize]) -> Result<(), TensorError> {
    if found == expected {
        return Ok(());
    }
    Err(TensorError::Shape { name: name.to_string(), found, expected: format!("{expected:?}") })
}

fn check_vec_shape(name: &str, found: &[usize], len: Option<usize>) -> Result<(), TensorError> {
    if found.len() == 1 && len.is_none_or(|len| found[0] == len) {
        return Ok(());
    }
    let expected = format!("[{}]", len.map_or("n".to_string(), |l| l.to_string()));
    Err(TensorError::Shape { name: name.to_string(), found: found.to_vec(), expected })
}

/// `name holds a non-finite value (NaN) at index 3` for the first NaN or infinity in `values`.
pub(crate) fn check_finite(name: &str, values: &[f32]) -> Result<(), String> {
    match values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((index, value)) => Err(format!("{name} holds a non-finite value ({value}) at index {index}")),
        None => Ok(()),
    }
}

/// Bytes at the start of a file that tell text from a binary file.
pub(crate) const TEXT_PROBE_BYTES: usize = 64;

/// Why `bytes` did not parse as safetensors, in the words of a user holding the wrong file: text
/// (a JSON or TOML file given as a model), a truncated file, or the parser's own reason.
fn not_safetensors(bytes: &[u8], error: &safetensors::SafeTensorError) -> String {
    let head = &bytes[..bytes.len().min(TEXT_PROBE_BYTES)];
    let reason = if is_text(head) {
        text_reason(head)
    } else if bytes.len() < 8 {
        format!("the file has {} bytes, fewer than the 8 of the header length", bytes.len())
    } else {
        let header_len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
        let rest = bytes.len() as u64 - 8;
        if header_len > rest {
            truncated_header_reason(header_len, rest)
        } else if let safetensors::SafeTensorError::MetadataIncompleteBuffer = error {
            "the tensor data does not match the sizes in the header (truncated file, or extra bytes)".to_string()
        } else {
            error.to_string()
        }
    };
    format!("not a valid safetensors file: {reason}")
}

/// The first bytes of an MCAP file (the MCAP specification's magic).
pub(crate) const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Whether the start of a file is text (a JSON or TOML file given as a model).
pub(crate) fn is_text(head: &[u8]) -> bool {
    head.iter().all(|b| b.is_ascii_graphic() || b.is_ascii_whitespace())
        || std::str::from_utf8(head).is_ok_and(|text| !text.contains('\0'))
}

fn text_reason(head: &[u8]) -> String {
    let start: String = String::from_utf8_lossy(head).lines().next().unwrap_or("").chars().take(24).collect();
    format!("it is text starting with {start:?}, not a binary safetensors model")
}

pub(crate) fn truncated_header_reason(header_len: u64, rest: u64) -> String {
    format!("the header length says {header_len} bytes but only {rest} follow (truncated or not safetensors)")
}

/// Scan the JSON header of a safetensors file: an error for a key given twice (at the top
/// level or in `__metadata__`); otherwise the bytes of tensor data the header's entries need
/// (the largest end offset), or `None` for a header that does not parse as one (the
/// safetensors parser then says why).
pub(crate) fn scan_header(header: &[u8]) -> Result<Option<u64>, String> {
    let mut deserializer = serde_json::Deserializer::from_slice(header);
    match serde::Deserializer::deserialize_map(&mut deserializer, HeaderScan) {
        Ok(Ok(data_len)) => Ok(Some(data_len)),
        Ok(Err(duplicate)) => Err(duplicate),
        Err(_) => Ok(None),
    }
}

/// The visitor of [`scan_header`].
struct HeaderScan;

/// The one field of a tensor entry [`scan_header`] needs.
#[derive(Deserialize)]
struct TensorEntry {
    data_offsets: (u64, u64),
}

impl<'de> serde::de::Visitor<'de> for HeaderScan {
    type Value = Result<u64, String>;

    fn expecting(&self, formatter: &mut std::fmt::Formatter) -> std::fmt::Result {
        formatter.write_str("a safetensors header")
    }

    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let mut keys = std::collections::HashSet::new();
        let mut data_len = 0u64;
        let mut duplicate = None;
        while let Some(key) = map.next_key::<String>()? {
            if key == "__metadata__" {
                let MetadataKeys(repeated) = map.next_value()?;
                if let Some(repeated) = repeated {
                    duplicate.get_or_insert(format!("metadata entry {repeated:?} appears twice in the header"));
                }
            } else {
                data_len = data_len.max(map.next_value::<TensorEntry>()?.data_offsets.1);
            }
            if !keys.insert(key.clone()) {
                duplicate.get_or_insert(format!("tensor key {key:?} appears twice in the header"));
            }
        }
        Ok(duplicate.map_or(Ok(data_len), Err))
    }
}

/// The first key of `__metadata__` given twice, if one is.
struct MetadataKeys(Option<String>);

impl<'de> Deserialize<'de> for MetadataKeys {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Keys;
        impl<'de> serde::de::Visitor<'de> for Keys {
            type Value = MetadataKeys;
            fn expecting(&self, formatter: &mut std::fmt::Formatter) -> std::fmt::Result {
                formatter.write_str("a map of strings")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<MetadataKeys, A::Error> {
                let mut keys = std::collections::HashSet::new();
                let mut repeated = None;
                while let Some(key) = map.next_key::<String>()? {
                    map.next_value::<serde::de::IgnoredAny>()?;
                    if !keys.insert(key.clone()) {
                        repeated.get_or_insert(key);
                    }
                }
                Ok(MetadataKeys(repeated))
            }
        }
        deserializer.deserialize_map(Keys)
    }
}

/// Lower-case hex of `bytes`.
pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tensors_read_back_by_name_and_errors_name_the_entry() {
        let mut out = TensorWriter::new();
        out.meta("count", "7");
        out.f32("a", vec![2, 2], vec![1.0, 2.0, 3.0, 4.0]);
        out.f64_scalar("b", 0.1);
        out.u32_vec("c", vec![5, 6]);
        out.bytes("d", vec![9u8; 3]);
        let header = out.header().unwrap();
        let bytes = out.to_bytes(&header);
        let file = TensorReader::parse(&bytes).unwrap();
        assert_eq!(file.f32("a", &[2, 2]).unwrap(), [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(file.f64_scalar("b").unwrap().to_bits(), 0.1f64.to_bits());
        assert_eq!(file.u32_vec("c", Some(2)).unwrap(), [5, 6]);
        assert_eq!(file.bytes("d", None).unwrap(), [9, 9, 9]);
        assert_eq!(file.number::<u64>("count").unwrap(), 7);
        assert_eq!(file.names(), ["a", "b", "c", "d"]);
        assert_eq!(file.f32("a", &[4]).unwrap_err().to_string(), "a has shape [2, 2], expected [4]");
        assert_eq!(file.f32("b", &[]).unwrap_err().to_string(), "b has dtype F64, expected F32");
        assert_eq!(file.f32("z", &[]).unwrap_err().to_string(), "missing tensor z");
        assert_eq!(file.bytes("d", Some(32)).unwrap_err().to_string(), "d has shape [3], expected [32]");
        assert_eq!(file.entry("nope").unwrap_err().to_string(), "metadata has no `nope` entry");
        assert_eq!(file.optional_number::<u64>("nope").unwrap(), None);
        out.meta("count", "x");
        let bytes = out.to_bytes(&out.header().unwrap());
        let file = TensorReader::parse(&bytes).unwrap();
        assert_eq!(file.number::<u64>("count").unwrap_err().to_string(), "count \"x\" is not a number");
    }
}
