//! The NumPy `.npy` array format (versions 1-3, little- and big-endian) and `.npz` archives
//! of them, as `numpy.save` / `numpy.savez` write them and `numpy.load` reads them.
use std::io::{Read, Seek, Write};
use std::path::Path;

use crate::error::{Error, Result};

const MAGIC: &[u8] = b"\x93NUMPY";

/// The element types kisgmm stores.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    F64,
    F32,
    U8,
}

impl Dtype {
    fn descr(self) -> &'static str {
        match self {
            Dtype::F64 => "<f8",
            Dtype::F32 => "<f4",
            Dtype::U8 => "|u1",
        }
    }

    fn size(self) -> usize {
        match self {
            Dtype::F64 => 8,
            Dtype::F32 => 4,
            Dtype::U8 => 1,
        }
    }

    /// numpy's name for it, for error messages.
    pub fn name(self) -> &'static str {
        match self {
            Dtype::F64 => "float64",
            Dtype::F32 => "float32",
            Dtype::U8 => "uint8",
        }
    }
}

/// The elements of an array.
#[derive(Clone, Debug, PartialEq)]
pub enum NpyData {
    F64(Vec<f64>),
    F32(Vec<f32>),
    U8(Vec<u8>),
}

impl NpyData {
    pub fn dtype(&self) -> Dtype {
        match self {
            NpyData::F64(_) => Dtype::F64,
            NpyData::F32(_) => Dtype::F32,
            NpyData::U8(_) => Dtype::U8,
        }
    }

    fn len(&self) -> usize {
        match self {
            NpyData::F64(v) => v.len(),
            NpyData::F32(v) => v.len(),
            NpyData::U8(v) => v.len(),
        }
    }
}

/// An n-dimensional array in C order.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: NpyData,
}

impl NpyArray {
    pub fn new(shape: Vec<usize>, data: NpyData) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        NpyArray { shape, data }
    }
}

/// Writes one array in `.npy` format version 1.0.
pub fn write_npy(w: &mut dyn Write, array: &NpyArray) -> std::io::Result<()> {
    let shape = match array.shape.len() {
        0 => "()".to_string(),
        1 => format!("({},)", array.shape[0]),
        _ => format!(
            "({})",
            array.shape.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")
        ),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}",
        array.data.dtype().descr()
    );
    // Magic (6) + version (2) + length (2) + header, padded to a multiple of 64 with '\n' last.
    let total = 10 + header.len() + 1;
    header.extend(std::iter::repeat_n(' ', total.next_multiple_of(64) - total));
    header.push('\n');
    w.write_all(MAGIC)?;
    w.write_all(&[1, 0])?;
    w.write_all(&(header.len() as u16).to_le_bytes())?;
    w.write_all(header.as_bytes())?;
    match &array.data {
        NpyData::F64(v) => {
            let mut buf = Vec::with_capacity(v.len() * 8);
            v.iter().for_each(|x| buf.extend_from_slice(&x.to_le_bytes()));
            w.write_all(&buf)
        }
        NpyData::F32(v) => {
            let mut buf = Vec::with_capacity(v.len() * 4);
            v.iter().for_each(|x| buf.extend_from_slice(&x.to_le_bytes()));
            w.write_all(&buf)
        }
        NpyData::U8(v) => w.write_all(v),
    }
}

/// The largest array a file may hold (2 GiB of data): a wrist-camera demo of 64 steps at
/// 84x84 is 1.4 MB; the limit stops a small archive from inflating into gigabytes.
pub const MAX_ARRAY_BYTES: usize = 2 << 30;

/// An array's header: what its data will be, read before any of the data is.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyHeader {
    pub shape: Vec<usize>,
    pub dtype: Dtype,
    big_endian: bool,
    /// Bytes of data that follow.
    bytes_len: usize,
}

/// Reads one `.npy` array. The error is a sentence about what is wrong with the bytes.
pub fn read_npy(r: &mut dyn Read) -> std::result::Result<NpyArray, String> {
    let header = read_npy_header(r)?;
    read_npy_data(r, header)
}

/// Reads an array whose shape must match `shape` (None where any extent goes), checked on
/// the header, before the data is read (or inflated, in an archive).
pub fn read_npy_shaped(r: &mut dyn Read, shape: &[Option<usize>]) -> std::result::Result<NpyArray, String> {
    let header = read_npy_header(r)?;
    check_extents(&header.shape, shape)?;
    read_npy_data(r, header)
}

/// `Err("shape is [..], expected [..]")` unless `got` fits `want` (None: any extent).
pub(crate) fn check_extents(got: &[usize], want: &[Option<usize>]) -> std::result::Result<(), String> {
    let ok = got.len() == want.len() && got.iter().zip(want).all(|(&g, w)| w.is_none_or(|w| w == g));
    if ok {
        return Ok(());
    }
    let want: Vec<String> = want
        .iter()
        .map(|s| s.map_or_else(|| "_".to_string(), |v| v.to_string()))
        .collect();
    Err(format!("shape is {got:?}, expected [{}]", want.join(", ")))
}

/// Reads the magic bytes and the header of a `.npy` array.
pub fn read_npy_header(r: &mut dyn Read) -> std::result::Result<NpyHeader, String> {
    let mut pre = [0u8; 8];
    r.read_exact(&mut pre)
        .map_err(|_| "truncated: no .npy header".to_string())?;
    if &pre[..6] != MAGIC {
        return Err("not a .npy array (bad magic bytes)".into());
    }
    let header_len = match pre[6] {
        1 => {
            let mut b = [0u8; 2];
            r.read_exact(&mut b).map_err(|_| "truncated .npy header")?;
            u16::from_le_bytes(b) as usize
        }
        2 | 3 => {
            let mut b = [0u8; 4];
            r.read_exact(&mut b).map_err(|_| "truncated .npy header")?;
            u32::from_le_bytes(b) as usize
        }
        v => return Err(format!("unsupported .npy format version {v}")),
    };
    if header_len > 1 << 20 {
        return Err(format!(".npy header of {header_len} bytes is implausible"));
    }
    let mut header = vec![0u8; header_len];
    r.read_exact(&mut header).map_err(|_| "truncated .npy header")?;
    let header = String::from_utf8_lossy(&header);
    let descr = dict_value(&header, "descr").ok_or("header has no 'descr'")?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    let fortran = dict_value(&header, "fortran_order").ok_or("header has no 'fortran_order'")?;
    if fortran.trim() != "False" {
        return Err("Fortran-ordered arrays are not supported (save with C order)".into());
    }
    let shape_str = dict_value(&header, "shape").ok_or("header has no 'shape'")?;
    let shape: Vec<usize> = shape_str
        .trim()
        .trim_start_matches('(')
        .trim_end_matches(')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().map_err(|_| format!("bad shape {shape_str}")))
        .collect::<std::result::Result<_, _>>()?;
    if shape.len() > 8 {
        return Err(format!("shape {shape:?} has more than 8 axes"));
    }
    let (dtype, big_endian) = match descr {
        "<f8" | "=f8" => (Dtype::F64, false),
        ">f8" => (Dtype::F64, true),
        "<f4" | "=f4" => (Dtype::F32, false),
        ">f4" => (Dtype::F32, true),
        "|u1" | "<u1" | ">u1" | "=u1" => (Dtype::U8, false),
        other => {
            return Err(format!(
                "unsupported dtype '{other}' (expected float64, float32 or uint8)"
            ));
        }
    };
    let count = shape
        .iter()
        .try_fold(1usize, |a, &b| a.checked_mul(b))
        .ok_or("shape overflows")?;
    let bytes_len = count.checked_mul(dtype.size()).ok_or("shape overflows")?;
    if bytes_len > MAX_ARRAY_BYTES {
        return Err(format!(
            "shape {shape:?} of {} is {bytes_len} bytes, above the limit of {MAX_ARRAY_BYTES}",
            dtype.name()
        ));
    }
    Ok(NpyHeader {
        shape,
        dtype,
        big_endian,
        bytes_len,
    })
}

/// Reads the data `header` announces, then checks that nothing follows it: at the end of an
/// archive member that read also checks the member's CRC (a flipped bit is an error, not
/// different numbers).
fn read_npy_data(r: &mut dyn Read, header: NpyHeader) -> std::result::Result<NpyArray, String> {
    let NpyHeader {
        shape,
        dtype,
        big_endian,
        bytes_len,
    } = header;
    let mut bytes = Vec::new();
    r.take(bytes_len as u64)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("cannot read data: {e}"))?;
    if bytes.len() != bytes_len {
        return Err(format!(
            "truncated: shape {shape:?} needs {bytes_len} bytes of data, found {}",
            bytes.len()
        ));
    }
    let mut after = [0u8; 1];
    match r.read(&mut after) {
        Ok(0) => {}
        Ok(_) => {
            return Err(format!(
                "bytes follow the {bytes_len} of data that shape {shape:?} needs"
            ));
        }
        Err(e) => return Err(format!("corrupt: {e}")),
    }
    let data = match dtype {
        Dtype::F64 => NpyData::F64(
            bytes
                .chunks_exact(8)
                .map(|c| {
                    let b: [u8; 8] = c.try_into().unwrap_or_default();
                    if big_endian {
                        f64::from_be_bytes(b)
                    } else {
                        f64::from_le_bytes(b)
                    }
                })
                .collect(),
        ),
        Dtype::F32 => NpyData::F32(
            bytes
                .chunks_exact(4)
                .map(|c| {
                    let b: [u8; 4] = c.try_into().unwrap_or_default();
                    if big_endian {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    }
                })
                .collect(),
        ),
        Dtype::U8 => NpyData::U8(bytes),
    };
    Ok(NpyArray { shape, data })
}

/// The text after `'key':` in a Python dict literal, up to the next top-level comma.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let start = header
        .find(&format!("'{key}'"))
        .or_else(|| header.find(&format!("\"{key}\"")))?;
    let rest = &header[start + key.len() + 2..];
    let rest = rest.trim_start().strip_prefix(':')?.trim_start();
    let mut depth = 0;
    for (i, ch) in rest.char_indices() {
        match ch {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' | '}' if depth == 0 => return Some(&rest[..i]),
            _ => {}
        }
    }
    None
}

/// Reads a `.npy` file holding a 2-D float64 array; returns (row-major values, rows, cols).
pub fn read_npy_matrix_f64(path: &Path) -> Result<(Vec<f64>, usize, usize)> {
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let a = read_npy(&mut f).map_err(|p| Error::invalid(path, "array", p))?;
    match (a.shape.as_slice(), a.data) {
        ([r, c], NpyData::F64(v)) => Ok((v, *r, *c)),
        (shape, data) => Err(Error::invalid(
            path,
            "array",
            format!(
                "expected a 2-D float64 array, found shape {shape:?} of {}",
                data.dtype().name()
            ),
        )),
    }
}

/// Writes a 2-D float64 array as a `.npy` file, atomically.
pub fn write_npy_matrix_f64(path: &Path, data: &[f64], rows: usize, cols: usize) -> Result<()> {
    let a = NpyArray::new(vec![rows, cols], NpyData::F64(data.to_vec()));
    crate::data::fsio::write_atomic(path, |w| write_npy(w, &a))
}

/// Writes named arrays as an uncompressed `.npz` archive (what `numpy.savez` makes).
pub(crate) fn write_npz(w: &mut dyn Write, arrays: &[(&str, &NpyArray)]) -> std::io::Result<()> {
    // The zip writer needs Seek; build the archive in memory, then write it out.
    let mut cursor = std::io::Cursor::new(Vec::new());
    {
        let mut zip = zip::ZipWriter::new(&mut cursor);
        let opts = zip::write::FileOptions::default()
            .compression_method(zip::CompressionMethod::Stored)
            .large_file(true);
        for (name, array) in arrays {
            zip.start_file(format!("{name}.npy"), opts)
                .map_err(std::io::Error::other)?;
            write_npy(&mut zip, array)?;
        }
        zip.finish().map_err(std::io::Error::other)?;
    }
    w.write_all(cursor.get_ref())
}

/// Writes named arrays to an `.npz` file, atomically.
pub fn write_npz_file(path: &Path, arrays: &[(&str, &NpyArray)]) -> Result<()> {
    crate::data::fsio::write_atomic(path, |w| write_npz(w, arrays))
}

/// Every array of an `.npz` file, in archive order, named without the `.npy` suffix.
pub fn read_npz_file(path: &Path) -> Result<Vec<(String, NpyArray)>> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut zip = zip::ZipArchive::new(file)
        .map_err(|e| Error::invalid(path, "file", format!("not a readable .npz archive: {e}")))?;
    let mut out = Vec::with_capacity(zip.len());
    for i in 0..zip.len() {
        let mut entry = zip
            .by_index(i)
            .map_err(|e| Error::invalid(path, "file", e.to_string()))?;
        let name = entry.name().trim_end_matches(".npy").to_string();
        let array = read_npy(&mut entry).map_err(|p| Error::invalid(path, name.clone(), p))?;
        out.push((name, array));
    }
    Ok(out)
}

/// An opened `.npz` archive.
pub(crate) struct NpzReader<R: Read + Seek> {
    zip: zip::ZipArchive<R>,
}

impl<R: Read + Seek> NpzReader<R> {
    pub(crate) fn new(r: R) -> std::result::Result<Self, String> {
        zip::ZipArchive::new(r)
            .map(|zip| NpzReader { zip })
            .map_err(|e| format!("not a readable .npz archive: {e}"))
    }

    /// The header of the array stored as `name.npy` (none of its data is read); Ok(None) if
    /// absent.
    pub(crate) fn header(&mut self, name: &str) -> std::result::Result<Option<NpyHeader>, String> {
        let mut file = match self.zip.by_name(&format!("{name}.npy")) {
            Ok(f) => f,
            Err(zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(format!("cannot read from archive: {e}")),
        };
        read_npy_header(&mut file).map(Some)
    }

    /// The array stored as `name.npy`, of the extents `shape` (None: any), checked before
    /// its data is inflated; Ok(None) if absent.
    pub(crate) fn array(
        &mut self,
        name: &str,
        shape: &[Option<usize>],
    ) -> std::result::Result<Option<NpyArray>, String> {
        let mut file = match self.zip.by_name(&format!("{name}.npy")) {
            Ok(f) => f,
            Err(zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(format!("cannot read from archive: {e}")),
        };
        read_npy_shaped(&mut file, shape).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_every_dtype() {
        for a in [
            NpyArray::new(vec![2, 3], NpyData::F64(vec![1.0, -2.5, 3.0, 1e-300, f64::MAX, 0.0])),
            NpyArray::new(vec![4], NpyData::F32(vec![1.0, 2.0, 3.5, -0.25])),
            NpyArray::new(vec![1, 2, 2, 3], NpyData::U8((0..12).collect())),
            NpyArray::new(vec![], NpyData::F64(vec![7.0])),
        ] {
            let mut buf = Vec::new();
            write_npy(&mut buf, &a).unwrap();
            assert_eq!(
                (buf.len() - a.data.len() * a.data.dtype().size()) % 64,
                0,
                "header aligned"
            );
            assert_eq!(read_npy(&mut buf.as_slice()).unwrap(), a);
        }
    }

    #[test]
    fn reads_big_endian_and_version_two() {
        let header = "{'descr': '>f8', 'fortran_order': False, 'shape': (2,), }\n";
        let mut buf = MAGIC.to_vec();
        buf.extend_from_slice(&[2, 0]);
        buf.extend_from_slice(&(header.len() as u32).to_le_bytes());
        buf.extend_from_slice(header.as_bytes());
        buf.extend_from_slice(&1.5f64.to_be_bytes());
        buf.extend_from_slice(&(-2.0f64).to_be_bytes());
        let a = read_npy(&mut buf.as_slice()).unwrap();
        assert_eq!(a.data, NpyData::F64(vec![1.5, -2.0]));
    }

    #[test]
    fn truncated_and_garbage_inputs_are_errors() {
        let a = NpyArray::new(vec![3], NpyData::F64(vec![1.0, 2.0, 3.0]));
        let mut buf = Vec::new();
        write_npy(&mut buf, &a).unwrap();
        let err = read_npy(&mut &buf[..buf.len() - 3]).unwrap_err();
        assert!(err.contains("truncated"), "{err}");
        assert!(read_npy(&mut &b"hello world"[..]).is_err());
        assert!(read_npy(&mut &buf[..5]).is_err());
        let fortran = String::from_utf8_lossy(&buf).replace("'fortran_order': False", "'fortran_order': True ");
        assert!(read_npy(&mut fortran.as_bytes()).is_err());
    }

    #[test]
    fn npz_round_trip() {
        let a = NpyArray::new(vec![2], NpyData::F64(vec![1.0, 2.0]));
        let b = NpyArray::new(vec![1, 1, 3], NpyData::U8(vec![1, 2, 3]));
        let mut buf = Vec::new();
        write_npz(&mut buf, &[("a", &a), ("b", &b)]).unwrap();
        let mut r = NpzReader::new(std::io::Cursor::new(buf)).unwrap();
        assert_eq!(r.array("a", &[None]).unwrap().unwrap(), a);
        assert_eq!(r.array("b", &[Some(1), None, Some(3)]).unwrap().unwrap(), b);
        assert_eq!(r.array("c", &[]).unwrap(), None);
        assert!(
            r.array("a", &[Some(3)])
                .unwrap_err()
                .contains("shape is [2], expected [3]")
        );
    }

    /// An archive member whose header declares 70 million rows of zeros (the data deflates
    /// to almost nothing) is refused from its header: nothing is inflated.
    #[test]
    fn a_zip_bomb_is_refused_before_it_is_inflated() {
        let rows = 70_000_000usize;
        let header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({rows}, 3), }}");
        let mut cursor = std::io::Cursor::new(Vec::new());
        {
            let mut zip = zip::ZipWriter::new(&mut cursor);
            let opts = zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Deflated);
            zip.start_file("ee_pos_in_world.npy", opts).unwrap();
            zip.write_all(MAGIC).unwrap();
            zip.write_all(&[1, 0]).unwrap();
            zip.write_all(&(header.len() as u16).to_le_bytes()).unwrap();
            zip.write_all(header.as_bytes()).unwrap();
            // 16 MB of zeros is enough to show the reader stops at the header.
            zip.write_all(&vec![0u8; 16 << 20]).unwrap();
            zip.finish().unwrap();
        }
        assert!(cursor.get_ref().len() < 1 << 20, "the archive is small");
        let mut r = NpzReader::new(std::io::Cursor::new(cursor.into_inner())).unwrap();
        let err = r.array("ee_pos_in_world", &[Some(32), Some(3)]).unwrap_err();
        assert_eq!(err, "shape is [70000000, 3], expected [32, 3]");
        assert_eq!(r.header("ee_pos_in_world").unwrap().unwrap().shape, vec![rows, 3]);
    }

    #[test]
    fn a_flipped_bit_in_an_archive_fails_its_crc() {
        let a = NpyArray::new(vec![4], NpyData::F64(vec![1.0, 2.0, 3.0, 4.0]));
        let mut buf = Vec::new();
        write_npz(&mut buf, &[("a", &a)]).unwrap();
        // The last data byte of the stored member: the high byte of 4.0's exponent.
        let at = buf.windows(8).position(|w| w == 4.0f64.to_le_bytes()).unwrap() + 7;
        buf[at] ^= 0x01;
        let mut r = NpzReader::new(std::io::Cursor::new(buf)).unwrap();
        let err = r.array("a", &[None]).unwrap_err();
        assert!(
            err.contains("corrupt") && err.to_lowercase().contains("checksum"),
            "{err}"
        );
    }

    #[test]
    fn an_array_above_the_size_limit_is_refused_from_its_header() {
        let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (100000, 100000), }\n";
        let mut buf = MAGIC.to_vec();
        buf.extend_from_slice(&[1, 0]);
        buf.extend_from_slice(&(header.len() as u16).to_le_bytes());
        buf.extend_from_slice(header.as_bytes());
        let err = read_npy(&mut buf.as_slice()).unwrap_err();
        assert!(err.contains("above the limit"), "{err}");
    }
}
