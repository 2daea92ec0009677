//! Checkpoints: one folder per checkpoint holding `tensors.safetensors` (network weights,
//! optimiser states, buffers) and `state.json` (counters, generator states, the size and hash
//! of the tensor file). A folder is written under a temporary name and renamed into place,
//! and the pointer files (`latest.json`, `best.json`) that name folders are written
//! atomically, so a kill at any moment leaves every named checkpoint complete. Reading
//! checks the hash, so a truncated or corrupted file gives an error naming it.
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::data::fsio::{write_atomic, write_bytes_atomic};
use crate::error::{Error, Result};

const FORMAT: &str = "kisgmm-checkpoint";
const VERSION: u32 = 1;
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
    /// FNV-1a 64 of the tensor file, hex.
    tensors_fnv1a64: String,
    state: S,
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

/// Writes checkpoint `name` under `root`: the tensors and `state`, complete or not at all.
/// An existing checkpoint of that name is replaced only once the new one is complete.
pub fn write_checkpoint<S: Serialize>(
    root: &Path,
    name: &str,
    tensors: &[(String, Tensor)],
    state: &S,
) -> Result<PathBuf> {
    fs::create_dir_all(root).map_err(|e| Error::io(root, e))?;
    let tmp = fresh_folder(root, name)?;
    let tensor_path = tmp.join(TENSORS);
    let bytes = safetensors_bytes(tensors)?;
    fs::write(&tensor_path, &bytes).map_err(|e| Error::io(&tensor_path, e))?;
    let file = StateFile {
        format: FORMAT.into(),
        version: VERSION,
        tensors_bytes: bytes.len() as u64,
        tensors_fnv1a64: format!("{:016x}", fnv1a64(&bytes)),
        state,
    };
    let json = serde_json::to_vec_pretty(&file).map_err(|e| Error::arg("checkpoint state", e.to_string()))?;
    write_bytes_atomic(&tmp.join(STATE), &json)?;
    fs::File::open(&tensor_path)
        .and_then(|f| f.sync_all())
        .map_err(|e| Error::io(&tensor_path, e))?;
    replace_folder(root, name, &tmp)
}

/// The safetensors file of `tensors`, as `Tensor::write_safetensors` writes it (the same
/// bytes), made in memory from the tensors' own bytes, so the file's hash needs no second
/// read of it. Measured on a drawer refinement's checkpoint (60 MB, `strace`), tch's writer,
/// which copies each tensor into a new zeroed buffer before writing it, took 0.20 s and
/// reading the file back for its hash 0.12 s; now the whole checkpoint takes 0.31 s against
/// 0.35, most of it the write call (0.18 s) and the FNV hash (75 ms).
fn safetensors_bytes(tensors: &[(String, Tensor)]) -> Result<Vec<u8>> {
    let cpu: Vec<(&str, Tensor)> = tensors
        .iter()
        .map(|(k, t)| (k.as_str(), t.to_device(tch::Device::Cpu).contiguous()))
        .collect();
    let views = cpu
        .iter()
        .map(|(k, t)| Ok((*k, TensorBytes::of(t)?)))
        .collect::<Result<Vec<_>>>()?;
    safetensors::tensor::serialize(views, &None)
        .map_err(|e| Error::arg("checkpoint tensors", format!("cannot be written as safetensors ({e})")))
}

/// A CPU tensor's memory, borrowed as safetensors takes a tensor's data.
struct TensorBytes<'a> {
    bytes: &'a [u8],
    shape: Vec<usize>,
    dtype: safetensors::Dtype,
}

impl<'a> TensorBytes<'a> {
    /// `t` must be on the CPU and contiguous.
    fn of(t: &'a Tensor) -> Result<Self> {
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
        Ok(TensorBytes {
            bytes,
            shape: t.size().iter().map(|&d| d as usize).collect(),
            dtype,
        })
    }
}

impl safetensors::View for TensorBytes<'_> {
    fn dtype(&self) -> safetensors::Dtype {
        self.dtype
    }

    fn shape(&self) -> &[usize] {
        &self.shape
    }

    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(self.bytes)
    }

    fn data_len(&self) -> usize {
        self.bytes.len()
    }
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
    if file.version != VERSION {
        return Err(invalid(
            &state_path,
            "version",
            format!("is {}, this build reads {VERSION}", file.version),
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
    let hash = format!("{:016x}", fnv1a64(&bytes));
    if hash != file.tensors_fnv1a64 {
        return Err(invalid(
            &tensor_path,
            "hash",
            format!(
                "FNV-1a {hash}, {STATE} recorded {} (one of the two corrupted)",
                file.tensors_fnv1a64
            ),
        ));
    }
    let tensors = Tensor::read_safetensors(&tensor_path)
        .map_err(|e| invalid(&tensor_path, "tensors", e.to_string()))?
        .into_iter()
        .collect();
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
        assert_eq!(safetensors_bytes(&tensors).unwrap(), fs::read(&path).unwrap());
        assert!(!strided.is_contiguous(), "the strided case is a strided tensor");
    }

    #[test]
    fn checkpoint_round_trips_and_damage_is_reported() {
        let root = std::env::temp_dir().join(format!("kisgmm-ckpt-{}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        let t = vec![("a.w".to_string(), Tensor::from_slice(&[1.0f32, 2.0, 3.0]))];
        let dir = write_checkpoint(&root, "ep-1", &t, &S { episode: 1 }).unwrap();
        let back: Checkpoint<S> = read_checkpoint(&dir).unwrap();
        assert_eq!(back.state, S { episode: 1 });
        assert!(back.tensors["a.w"].equal(&t[0].1));
        // Rewriting replaces it whole.
        write_checkpoint(&root, "ep-1", &t, &S { episode: 2 }).unwrap();
        assert_eq!(read_checkpoint::<S>(&dir).unwrap().state.episode, 2);

        let tp = dir.join(TENSORS);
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
