//! Checkpoints: one folder per checkpoint holding `tensors.safetensors` (network weights,
//! optimiser states, buffers) and `state.json` (counters, generator states, the size and hash
//! of the tensor file). A folder is written under a temporary name and renamed into place,
//! and the pointer files (`latest.json`, `best.json`) that name folders are written
//! atomically, so a kill at any moment leaves every named checkpoint complete. Reading
//! checks the hash, so a truncated or corrupted file gives an error naming it.
use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::data::fsio::{write_atomic, write_bytes_atomic};
use crate::error::{Error, Result};

const FORMAT: &str = "kisgmm-checkpoint";
/// Version 2 checks the tensor file by CRC-32 where version 1 (still read) used FNV-1a.
const VERSION: u32 = 2;
const TENSORS: &str = "tensors.safetensors";
const STATE: &str = "state.json";

/// The exact state of a ChaCha8 generator.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    /// The word position, split in two halves (JSON numbers stop at 64 bits).
    pub word_pos_hi: u64,
    pub word_pos_lo: u64,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> RngState {
        let pos = rng.get_word_pos();
        RngState {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos_hi: (pos >> 64) as u64,
            word_pos_lo: pos as u64,
        }
    }

    pub fn restore(&self) -> ChaCha8Rng {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(((self.word_pos_hi as u128) << 64) | self.word_pos_lo as u128);
        rng
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StateFile<S> {
    format: String,
    version: u32,
    tensors_bytes: u64,
    /// CRC-32 (IEEE) of the tensor file, hex: version 2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    tensors_crc32: Option<String>,
    /// FNV-1a 64 of the tensor file, hex: version 1, still read.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    tensors_fnv1a64: Option<String>,
    state: S,
}

/// The hash a checkpoint version records for its tensor file.
struct TensorHash<'a> {
    /// Its field in `state.json`.
    field: &'static str,
    algorithm: &'static str,
    /// The value recorded (None where the field is missing).
    recorded: Option<&'a str>,
    /// The hash of the bytes, as the field records it.
    of: fn(&[u8]) -> String,
}

impl<S> StateFile<S> {
    fn tensor_hash(&self) -> TensorHash<'_> {
        if self.version == 1 {
            TensorHash {
                field: "tensors_fnv1a64",
                algorithm: "FNV-1a",
                recorded: self.tensors_fnv1a64.as_deref(),
                of: |b| format!("{:016x}", fnv1a64(b)),
            }
        } else {
            TensorHash {
                field: "tensors_crc32",
                algorithm: "CRC-32",
                recorded: self.tensors_crc32.as_deref(),
                of: |b| crc32_hex(crc32fast::hash(b)),
            }
        }
    }
}

fn crc32_hex(crc: u32) -> String {
    format!("{crc:08x}")
}

fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn invalid(path: &Path, field: &str, problem: impl Into<String>) -> Error {
    Error::Invalid {
        path: path.to_path_buf(),
        field: field.to_string(),
        problem: problem.into(),
    }
}

/// One tensor to write into a checkpoint: a tch tensor, or the bytes of one (row-major,
/// little-endian) in consecutive parts, so that data kept outside tensors (KEY's frame set,
/// one buffer per frame) goes to the file without first being gathered into a tensor.
pub enum CheckpointTensor<'a> {
    Tensor(Tensor),
    Parts {
        dtype: safetensors::Dtype,
        shape: Vec<usize>,
        parts: Vec<&'a [u8]>,
    },
}

impl From<Tensor> for CheckpointTensor<'_> {
    fn from(t: Tensor) -> Self {
        CheckpointTensor::Tensor(t)
    }
}

impl From<&Tensor> for CheckpointTensor<'_> {
    fn from(t: &Tensor) -> Self {
        CheckpointTensor::Tensor(t.shallow_clone())
    }
}

/// Writes checkpoint `name` under `root`: the tensors and `state`, complete or not at all.
/// An existing checkpoint of that name is replaced only once the new one is complete.
pub fn write_checkpoint<'a, S: Serialize>(
    root: &Path,
    name: &str,
    tensors: impl IntoIterator<Item = (String, CheckpointTensor<'a>)>,
    state: &S,
) -> Result<PathBuf> {
    fs::create_dir_all(root).map_err(|e| Error::io(root, e))?;
    let tmp = fresh_folder(root, name)?;
    let tensor_path = tmp.join(TENSORS);
    let (tensors_bytes, crc) = write_tensor_file(&tensor_path, tensors)?;
    let file = StateFile {
        format: FORMAT.into(),
        version: VERSION,
        tensors_bytes,
        tensors_crc32: Some(crc32_hex(crc)),
        tensors_fnv1a64: None,
        state,
    };
    let json = serde_json::to_vec_pretty(&file).map_err(|e| Error::arg("checkpoint state", e.to_string()))?;
    write_bytes_atomic(&tmp.join(STATE), &json)?;
    replace_folder(root, name, &tmp)
}

/// A writer that keeps the CRC-32 and the count of the bytes through it.
struct Crc32Writer<W> {
    inner: W,
    crc: crc32fast::Hasher,
    len: u64,
}

impl<W: Write> Write for Crc32Writer<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.crc.update(&buf[..n]);
        self.len += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// A tensor's entry in the file: its bytes as borrowed parts, and what the header says.
struct Entry<'a> {
    name: String,
    dtype: safetensors::Dtype,
    shape: Vec<usize>,
    parts: Vec<&'a [u8]>,
    len: usize,
}

impl<'a> Entry<'a> {
    /// The entry of `t`, its memory borrowed; `t` must be a dense CPU tensor in one block.
    fn of_tensor(name: String, t: &'a Tensor) -> Result<Self> {
        let dtype = safetensors::Dtype::try_from(t.kind())?;
        if t.device() != tch::Device::Cpu || !t.is_contiguous() || t.is_sparse() {
            return Err(Error::arg(
                "checkpoint tensors",
                "a tensor to write is not a dense CPU tensor in one block",
            ));
        }
        let len = t.numel() * t.kind().elt_size_in_bytes();
        let bytes = if len == 0 {
            &[][..]
        } else {
            // SAFETY: a dense contiguous CPU tensor holds its `numel` elements of
            // `elt_size_in_bytes` each in one block at `data_ptr`; the slice borrows `t`,
            // which keeps that storage alive, and nothing writes to it while the checkpoint
            // is made (the job's own thread makes it, between episodes).
            unsafe { std::slice::from_raw_parts(t.data_ptr() as *const u8, len) }
        };
        Ok(Entry {
            name,
            dtype,
            shape: t.size().iter().map(|&d| d as usize).collect(),
            parts: vec![bytes],
            len,
        })
    }
}

/// The safetensors header `{name: {dtype, shape, data_offsets}, ...}` in the entries' order.
struct Header<'e, 'a>(&'e [Entry<'a>]);

impl Serialize for Header<'_, '_> {
    fn serialize<Ser: serde::Serializer>(&self, serializer: Ser) -> std::result::Result<Ser::Ok, Ser::Error> {
        use serde::ser::SerializeMap;
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        let mut offset = 0;
        for e in self.0 {
            let info = safetensors::tensor::TensorInfo {
                dtype: e.dtype,
                shape: e.shape.clone(),
                data_offsets: (offset, offset + e.len),
            };
            map.serialize_entry(&e.name, &info)?;
            offset += e.len;
        }
        map.end()
    }
}

/// Writes `tensors` to `path` as a safetensors file, synced to disk, streamed from the
/// tensors' own memory; returns its size and CRC-32. The bytes are those
/// `Tensor::write_safetensors` writes (a test compares them): the entries sorted by
/// descending dtype and then by name, the header padded with spaces to 8 bytes. Measured on a
/// drawer refinement's checkpoint (60 MB, most of it KEY's 1,000 frames), gathering the
/// frames into tensors, the file into one buffer and hashing that with FNV-1a took about
/// 0.55 s of the 0.73 s a checkpoint took (`strace`); streamed, it takes 0.16 s, 0.13 s of
/// it the write call.
fn write_tensor_file<'a>(
    path: &Path,
    tensors: impl IntoIterator<Item = (String, CheckpointTensor<'a>)>,
) -> Result<(u64, u32)> {
    // The tch tensors as dense CPU tensors, kept alive while their memory is written.
    let mut held: Vec<(String, Tensor)> = Vec::new();
    let mut entries: Vec<Entry<'a>> = Vec::new();
    for (name, t) in tensors {
        match t {
            CheckpointTensor::Tensor(t) => held.push((name, t.to_device(tch::Device::Cpu).contiguous())),
            CheckpointTensor::Parts { dtype, shape, parts } => {
                let len: usize = parts.iter().map(|p| p.len()).sum();
                let expected = shape.iter().product::<usize>() * dtype.size();
                if len != expected {
                    return Err(Error::arg(
                        "checkpoint tensors",
                        format!("{name}: {len} bytes for shape {shape:?} of {dtype:?} ({expected} expected)"),
                    ));
                }
                entries.push(Entry {
                    name,
                    dtype,
                    shape,
                    parts,
                    len,
                });
            }
        }
    }
    let views = held
        .iter()
        .map(|(name, t)| Entry::of_tensor(name.clone(), t))
        .collect::<Result<Vec<_>>>()?;
    let mut entries: Vec<Entry<'_>> = entries.into_iter().chain(views).collect();
    entries.sort_by(|l, r| r.dtype.cmp(&l.dtype).then_with(|| l.name.cmp(&r.name)));
    let mut header = serde_json::to_vec(&Header(&entries))
        .map_err(|e| Error::arg("checkpoint tensors", format!("header cannot be written ({e})")))?;
    header.resize(header.len().next_multiple_of(8), b' ');
    let file = fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut out = Crc32Writer {
        inner: std::io::BufWriter::with_capacity(1 << 20, file),
        crc: crc32fast::Hasher::new(),
        len: 0,
    };
    let written = (|| -> std::io::Result<()> {
        out.write_all(&(header.len() as u64).to_le_bytes())?;
        out.write_all(&header)?;
        for e in &entries {
            for p in &e.parts {
                out.write_all(p)?;
            }
        }
        out.flush()
    })();
    written.map_err(|e| Error::io(path, e))?;
    let (len, crc) = (out.len, out.crc.finalize());
    let file = out.inner.into_inner().map_err(|e| Error::io(path, e.into_error()))?;
    file.sync_all().map_err(|e| Error::io(path, e))?;
    Ok((len, crc))
}

/// Makes checkpoint `to` under `root` the same as checkpoint `from` there, complete or not at
/// all, replacing an existing `to` only once the copy is complete. The files are hard links
/// where the file system has them: a checkpoint's files are never rewritten in place (a new
/// checkpoint of a name is a new folder renamed over the old), so the copy stays as it was;
/// copied, the kept bests took about 3 GB of table 1's work folder. A job's `best` is its
/// latest checkpoint kept under its own name: measured on a drawer refinement (60 MB of
/// tensors, most of them KEY's frame set), writing it a second time took 0.27 s, linking
/// it 3 ms.
pub fn copy_checkpoint(root: &Path, from: &str, to: &str) -> Result<PathBuf> {
    let src = root.join(from);
    let tmp = fresh_folder(root, to)?;
    for entry in fs::read_dir(&src).map_err(|e| Error::io(&src, e))? {
        let entry = entry.map_err(|e| Error::io(&src, e))?;
        let copy = tmp.join(entry.file_name());
        if fs::hard_link(entry.path(), &copy).is_err() {
            fs::copy(entry.path(), &copy).map_err(|e| Error::io(&copy, e))?;
            fs::File::open(&copy)
                .and_then(|f| f.sync_all())
                .map_err(|e| Error::io(&copy, e))?;
        }
    }
    replace_folder(root, to, &tmp)
}

/// An empty folder under `root` to make checkpoint `name` in before [`replace_folder`]
/// renames it into place (a leftover of an earlier kill of this process id removed first).
fn fresh_folder(root: &Path, name: &str) -> Result<PathBuf> {
    let tmp = root.join(format!(".{name}.tmp-{}", std::process::id()));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    }
    fs::create_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    Ok(tmp)
}

/// Renames the complete folder `tmp` to `name` under `root`, an existing one moved aside
/// first and removed after.
fn replace_folder(root: &Path, name: &str, tmp: &Path) -> Result<PathBuf> {
    let dst = root.join(name);
    let old = root.join(format!(".{name}.old-{}", std::process::id()));
    if old.exists() {
        fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
    }
    let had_old = dst.exists();
    if had_old {
        fs::rename(&dst, &old).map_err(|e| Error::io(&dst, e))?;
    }
    fs::rename(tmp, &dst).map_err(|e| Error::io(&dst, e))?;
    if had_old {
        // The new checkpoint is in place; a leftover `.old` folder is only disk space, and
        // the next write of this name clears it.
        let _ = fs::remove_dir_all(&old);
    }
    Ok(dst)
}

/// The tensor `key` of a checkpoint, or an error naming it.
pub(crate) fn tensor<'a>(tensors: &'a BTreeMap<String, Tensor>, key: &str) -> Result<&'a Tensor> {
    tensors
        .get(key)
        .ok_or_else(|| Error::arg("checkpoint", format!("tensor {key} is missing")))
}

/// A checkpoint read back.
pub struct Checkpoint<S> {
    pub path: PathBuf,
    pub tensors: BTreeMap<String, Tensor>,
    pub state: S,
}

/// The state of the checkpoint folder `dir` alone (no tensors read), format-checked.
pub fn read_checkpoint_state<S: for<'de> Deserialize<'de>>(dir: &Path) -> Result<S> {
    Ok(read_state_file(dir)?.state)
}

fn read_state_file<S: for<'de> Deserialize<'de>>(dir: &Path) -> Result<StateFile<S>> {
    let state_path = dir.join(STATE);
    let text = fs::read(&state_path).map_err(|e| Error::io(&state_path, e))?;
    let file: StateFile<S> = serde_json::from_slice(&text)
        .map_err(|e| invalid(&state_path, "state", format!("not a readable checkpoint state ({e})")))?;
    if file.format != FORMAT {
        return Err(invalid(
            &state_path,
            "format",
            format!("is {:?}, expected {FORMAT:?}", file.format),
        ));
    }
    if file.version == 0 || file.version > VERSION {
        return Err(invalid(
            &state_path,
            "version",
            format!("is {}, this build reads 1 to {VERSION}", file.version),
        ));
    }
    let hash = file.tensor_hash();
    if hash.recorded.is_none() {
        return Err(invalid(
            &state_path,
            hash.field,
            format!("is missing (a version {} checkpoint records it)", file.version),
        ));
    }
    Ok(file)
}

/// Reads the checkpoint folder `dir`, checking its format, size and hash.
pub fn read_checkpoint<S: for<'de> Deserialize<'de>>(dir: &Path) -> Result<Checkpoint<S>> {
    let file: StateFile<S> = read_state_file(dir)?;
    let tensor_path = dir.join(TENSORS);
    let bytes = fs::read(&tensor_path).map_err(|e| Error::io(&tensor_path, e))?;
    if bytes.len() as u64 != file.tensors_bytes {
        return Err(invalid(
            &tensor_path,
            "size",
            format!(
                "{} bytes, {STATE} recorded {} (one of the two truncated or damaged)",
                bytes.len(),
                file.tensors_bytes
            ),
        ));
    }
    let expected = file.tensor_hash();
    let (hash, recorded) = ((expected.of)(&bytes), expected.recorded.unwrap_or_default());
    if hash != recorded {
        return Err(invalid(
            &tensor_path,
            "hash",
            format!(
                "{} {hash}, {STATE} recorded {recorded} (one of the two corrupted)",
                expected.algorithm
            ),
        ));
    }
    // The tensors from the bytes read and checked above, as `Tensor::read_safetensors` makes
    // them, without reading the file a second time.
    let parsed = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| invalid(&tensor_path, "tensors", format!("not a safetensors file ({e:?})")))?;
    let tensors = parsed
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            Tensor::try_from(view)
                .map(|t| (name.clone(), t))
                .map_err(|e| invalid(&tensor_path, &name, e.to_string()))
        })
        .collect::<Result<BTreeMap<_, _>>>()?;
    Ok(Checkpoint {
        path: dir.to_path_buf(),
        tensors,
        state: file.state,
    })
}

/// A pointer file naming a checkpoint folder beside it, with a note (episode, success rate).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointPointer {
    pub checkpoint: String,
    pub episode: usize,
    pub success_rate: Option<f64>,
}

/// Writes the pointer file `root/<which>.json` atomically.
pub fn write_pointer(root: &Path, which: &str, p: &CheckpointPointer) -> Result<()> {
    let path = root.join(format!("{which}.json"));
    let json = serde_json::to_vec_pretty(p).map_err(|e| Error::arg("checkpoint pointer", e.to_string()))?;
    write_atomic(&path, |w| w.write_all(&json))
}

/// Reads `root/<which>.json`; None when it does not exist.
pub fn read_pointer(root: &Path, which: &str) -> Result<Option<CheckpointPointer>> {
    let path = root.join(format!("{which}.json"));
    if !path.exists() {
        return Ok(None);
    }
    let text = fs::read(&path).map_err(|e| Error::io(&path, e))?;
    let p: CheckpointPointer = serde_json::from_slice(&text)
        .map_err(|e| invalid(&path, "pointer", format!("not a checkpoint pointer ({e})")))?;
    if p.checkpoint.contains('/') || p.checkpoint.contains("..") {
        return Err(invalid(&path, "checkpoint", "must name a folder beside the pointer"));
    }
    Ok(Some(p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use tch::Kind;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct S {
        episode: usize,
    }

    #[test]
    fn rng_state_round_trips_mid_stream() {
        let mut a = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..37 {
            let _: u32 = a.r#gen();
        }
        let mut b = RngState::of(&a).restore();
        let xa: Vec<u64> = (0..10).map(|_| a.r#gen()).collect();
        let xb: Vec<u64> = (0..10).map(|_| b.r#gen()).collect();
        assert_eq!(xa, xb);
    }

    #[test]
    fn checkpoint_tensors_are_the_bytes_tch_writes() {
        let dir = tempfile::tempdir().unwrap();
        let strided = Tensor::arange(12, (Kind::Float, tch::Device::Cpu)).view([3, 4]).tr();
        let tensors: Vec<(String, Tensor)> = vec![
            (
                "b.frames".into(),
                Tensor::arange(3000, (Kind::Int64, tch::Device::Cpu))
                    .remainder(251)
                    .to_kind(Kind::Uint8)
                    .view([3, 10, 100]),
            ),
            ("a.w".into(), Tensor::from_slice(&[1.5f32, -2.0, 3.25])),
            ("a.steps".into(), Tensor::from_slice(&[7i64, 9])),
            (
                "c.bf16".into(),
                Tensor::from_slice(&[0.1f32, 0.2]).to_kind(Kind::BFloat16),
            ),
            ("c.mask".into(), Tensor::from_slice(&[true, false, true])),
            (
                "d.empty".into(),
                Tensor::zeros([0, 5], (Kind::Double, tch::Device::Cpu)),
            ),
            ("e.strided".into(), strided.shallow_clone()),
        ];
        let path = dir.path().join("tch.safetensors");
        let contiguous: Vec<(String, Tensor)> = tensors.iter().map(|(k, t)| (k.clone(), t.contiguous())).collect();
        Tensor::write_safetensors(&contiguous, &path).unwrap();
        let tch_bytes = fs::read(&path).unwrap();
        let ours = dir.path().join("ours.safetensors");
        let (len, crc) = write_tensor_file(&ours, tensors.iter().map(|(k, t)| (k.clone(), t.into()))).unwrap();
        let our_bytes = fs::read(&ours).unwrap();
        assert_eq!(our_bytes, tch_bytes);
        assert_eq!((len, crc), (tch_bytes.len() as u64, crc32fast::hash(&tch_bytes)));
        // The same with the frames written from parts (three frames of 1,000 bytes each, and
        // a tensor of f32 given as its bytes), as KEY's frame set writes them.
        let frames: Vec<u8> = Vec::try_from(tensors[0].1.flatten(0, -1)).unwrap();
        let w = [1.5f32, -2.0, 3.25];
        let parts = tensors.iter().map(|(k, t)| match k.as_str() {
            "b.frames" => (
                k.clone(),
                CheckpointTensor::Parts {
                    dtype: safetensors::Dtype::U8,
                    shape: vec![3, 10, 100],
                    parts: frames.chunks(1000).collect(),
                },
            ),
            "a.w" => (
                k.clone(),
                CheckpointTensor::Parts {
                    dtype: safetensors::Dtype::F32,
                    shape: vec![3],
                    parts: vec![bytemuck::cast_slice(&w)],
                },
            ),
            _ => (k.clone(), t.into()),
        });
        let from_parts = dir.path().join("parts.safetensors");
        write_tensor_file(&from_parts, parts).unwrap();
        assert_eq!(fs::read(&from_parts).unwrap(), tch_bytes);
        // Parts that do not fill the shape are refused, naming the tensor.
        let short = [(
            "f.short".to_string(),
            CheckpointTensor::Parts {
                dtype: safetensors::Dtype::F32,
                shape: vec![2],
                parts: vec![&[0u8; 7][..]],
            },
        )];
        let e = write_tensor_file(&dir.path().join("short.safetensors"), short)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("f.short") && e.contains("7 bytes"), "{e}");
        assert!(!strided.is_contiguous(), "the strided case is a strided tensor");
    }

    #[test]
    fn checkpoint_round_trips_and_damage_is_reported() {
        let root = std::env::temp_dir().join(format!("kisgmm-ckpt-{}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        let t = vec![("a.w".to_string(), Tensor::from_slice(&[1.0f32, 2.0, 3.0]))];
        let parts = || t.iter().map(|(k, v)| (k.clone(), CheckpointTensor::from(v)));
        let dir = write_checkpoint(&root, "ep-1", parts(), &S { episode: 1 }).unwrap();
        let back: Checkpoint<S> = read_checkpoint(&dir).unwrap();
        assert_eq!(back.state, S { episode: 1 });
        assert!(back.tensors["a.w"].equal(&t[0].1));
        // Rewriting replaces it whole.
        write_checkpoint(&root, "ep-1", parts(), &S { episode: 2 }).unwrap();
        assert_eq!(read_checkpoint::<S>(&dir).unwrap().state.episode, 2);

        // A version 1 checkpoint (its tensor file hashed by FNV-1a) is still read, and the
        // hash a version records is the one it needs.
        let tp = dir.join(TENSORS);
        let state_v2 = fs::read_to_string(dir.join(STATE)).unwrap();
        let mut v1: serde_json::Value = serde_json::from_str(&state_v2).unwrap();
        let fnv = format!("{:016x}", fnv1a64(&fs::read(&tp).unwrap()));
        v1["version"] = 1.into();
        v1.as_object_mut().unwrap().remove("tensors_crc32");
        v1["tensors_fnv1a64"] = fnv.into();
        fs::write(dir.join(STATE), serde_json::to_vec(&v1).unwrap()).unwrap();
        let back: Checkpoint<S> = read_checkpoint(&dir).unwrap();
        assert!(back.tensors["a.w"].equal(&t[0].1));
        v1["tensors_fnv1a64"] = "0123456789abcdef".into();
        fs::write(dir.join(STATE), serde_json::to_vec(&v1).unwrap()).unwrap();
        let e = read_checkpoint::<S>(&dir).err().unwrap().to_string();
        assert!(e.contains("FNV-1a") && e.contains("corrupted"), "{e}");
        v1.as_object_mut().unwrap().remove("tensors_fnv1a64");
        fs::write(dir.join(STATE), serde_json::to_vec(&v1).unwrap()).unwrap();
        let e = read_checkpoint::<S>(&dir).err().unwrap().to_string();
        assert!(e.contains("tensors_fnv1a64") && e.contains("missing"), "{e}");
        v1["version"] = 3.into();
        fs::write(dir.join(STATE), serde_json::to_vec(&v1).unwrap()).unwrap();
        let e = read_checkpoint::<S>(&dir).err().unwrap().to_string();
        assert!(e.contains("version") && e.contains("reads 1 to 2"), "{e}");
        fs::write(dir.join(STATE), &state_v2).unwrap();

        let mut bytes = fs::read(&tp).unwrap();
        let n = bytes.len();
        bytes[n - 3] ^= 0x40;
        fs::write(&tp, &bytes).unwrap();
        let e = read_checkpoint::<S>(&dir).err().unwrap().to_string();
        assert!(e.contains("tensors.safetensors") && e.contains("corrupted"), "{e}");
        fs::write(&tp, &bytes[..n / 2]).unwrap();
        let e = read_checkpoint::<S>(&dir).err().unwrap().to_string();
        assert!(e.contains("truncated"), "{e}");
        fs::write(dir.join(STATE), b"{\"format\": ").unwrap();
        let e = read_checkpoint::<S>(&dir).err().unwrap().to_string();
        assert!(e.contains("state.json"), "{e}");

        write_pointer(
            &root,
            "latest",
            &CheckpointPointer {
                checkpoint: "ep-1".into(),
                episode: 1,
                success_rate: None,
            },
        )
        .unwrap();
        assert_eq!(read_pointer(&root, "latest").unwrap().unwrap().checkpoint, "ep-1");
        assert!(read_pointer(&root, "best").unwrap().is_none());
        let _ = fs::remove_dir_all(&root);
    }
}
