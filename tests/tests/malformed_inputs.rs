//! Every malformed input gives an error that names the file and the field, and no panic.
use std::path::Path;

use kisgmm_core::{
    DatasetWriter, DemoDataset, Error, MANIFEST_FILE, NpyArray, NpyData, Skill, read_npz_file, write_npz_file,
};
use kisgmm_tests::demos_with_images;

/// A valid one-demo dataset with images in a fresh folder.
fn dataset() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let (info, demos) = demos_with_images(1, 6, 8, 9);
    DatasetWriter::open_or_create(dir.path(), info)
        .unwrap()
        .append(&demos[0])
        .unwrap();
    dir
}

/// Rewrites demo_0000.npz with `edit` applied to its arrays.
fn edit_demo(dir: &Path, edit: impl FnOnce(&mut Vec<(String, NpyArray)>)) {
    let path = dir.join("demo_0000.npz");
    let mut arrays = read_npz_file(&path).unwrap();
    edit(&mut arrays);
    let refs: Vec<(&str, &NpyArray)> = arrays.iter().map(|(n, a)| (n.as_str(), a)).collect();
    write_npz_file(&path, &refs).unwrap();
}

fn array<'a>(arrays: &'a mut [(String, NpyArray)], name: &str) -> &'a mut NpyArray {
    &mut arrays.iter_mut().find(|(n, _)| n == name).unwrap().1
}

/// Loads the dataset, expecting an `Invalid` error for `file` and `field` mentioning `needle`.
fn expect_invalid(dir: &Path, file: &str, field: &str, needle: &str) {
    let err = DemoDataset::load(dir).expect_err("malformed input must be rejected");
    match &err {
        Error::Invalid {
            path,
            field: f,
            problem,
        } => {
            assert!(path.ends_with(file), "error names {} not {file}: {err}", path.display());
            assert_eq!(f, field, "{err}");
            assert!(problem.contains(needle), "`{problem}` lacks `{needle}`");
        }
        other => panic!("expected an Invalid error for {field}, got {other}"),
    }
    let text = err.to_string();
    assert!(
        text.contains(file) && text.contains(field),
        "message names file and field: {text}"
    );
}

#[test]
fn missing_array() {
    let d = dataset();
    edit_demo(d.path(), |a| a.retain(|(n, _)| n != "ee_pos_in_world"));
    expect_invalid(d.path(), "demo_0000.npz", "ee_pos_in_world", "missing");
}

#[test]
fn wrong_shape() {
    let d = dataset();
    edit_demo(d.path(), |a| {
        let arr = array(a, "ee_pos_in_world");
        let n = arr.shape[0];
        *arr = NpyArray::new(vec![n, 2], NpyData::F64(vec![0.0; n * 2]));
    });
    expect_invalid(d.path(), "demo_0000.npz", "ee_pos_in_world", "shape");
}

#[test]
fn wrong_dtype() {
    let d = dataset();
    edit_demo(d.path(), |a| {
        let arr = array(a, "t_secs");
        if let NpyData::F64(v) = &arr.data {
            arr.data = NpyData::F32(v.iter().map(|&x| x as f32).collect());
        }
    });
    expect_invalid(d.path(), "demo_0000.npz", "t_secs", "float64");
    let d = dataset();
    edit_demo(d.path(), |a| {
        let arr = array(a, "rgb");
        if let NpyData::U8(v) = &arr.data {
            arr.data = NpyData::F64(v.iter().map(|&x| x as f64).collect());
        }
    });
    expect_invalid(d.path(), "demo_0000.npz", "rgb", "uint8");
}

#[test]
fn non_finite_values() {
    let d = dataset();
    edit_demo(d.path(), |a| {
        if let NpyData::F64(v) = &mut array(a, "ee_pos_in_world").data {
            v[7] = f64::NAN;
        }
    });
    expect_invalid(d.path(), "demo_0000.npz", "ee_pos_in_world", "not finite");
    let d = dataset();
    edit_demo(d.path(), |a| {
        if let NpyData::F32(v) = &mut array(a, "depth_m").data {
            v[3] = f32::INFINITY;
        }
    });
    expect_invalid(d.path(), "demo_0000.npz", "depth_m", "finite");
}

#[test]
fn too_short_demo() {
    let d = dataset();
    edit_demo(d.path(), |a| {
        for (_, arr) in a.iter_mut() {
            if arr.shape.len() >= 1 && arr.shape[0] > 3 {
                let per_row: usize = arr.shape[1..].iter().product();
                arr.shape[0] = 5;
                match &mut arr.data {
                    NpyData::F64(v) => v.truncate(5 * per_row),
                    NpyData::F32(v) => v.truncate(5 * per_row),
                    NpyData::U8(v) => v.truncate(5 * per_row),
                }
            }
        }
    });
    expect_invalid(d.path(), "demo_0000.npz", "t_secs", "at least");
}

#[test]
fn mismatched_rate() {
    let d = dataset();
    edit_demo(d.path(), |a| {
        if let NpyData::F64(v) = &mut array(a, "t_secs").data {
            v.iter_mut().enumerate().for_each(|(i, t)| *t = i as f64 / 20.0);
        }
    });
    expect_invalid(d.path(), "demo_0000.npz", "t_secs", "control rate");
    // Appending demos recorded at another rate is refused by the writer.
    let d = dataset();
    let (mut info, demos) = demos_with_images(1, 6, 8, 9);
    info.control_hz = 20.0;
    let err = DatasetWriter::open_or_create(d.path(), info).unwrap_err();
    assert_eq!(err.field(), Some("control_hz"), "{err}");
    let _ = demos;
}

#[test]
fn images_without_depth() {
    let d = dataset();
    edit_demo(d.path(), |a| a.retain(|(n, _)| n != "depth_m"));
    expect_invalid(d.path(), "demo_0000.npz", "depth_m", "missing");
}

#[test]
fn broken_camera_pose() {
    let d = dataset();
    edit_demo(d.path(), |a| {
        if let NpyData::F64(v) = &mut array(a, "world_from_camera").data {
            v[0] = 2.0;
        }
    });
    expect_invalid(d.path(), "demo_0000.npz", "world_from_camera", "orthonormal");
}

#[test]
fn not_a_unit_quaternion() {
    let d = dataset();
    edit_demo(d.path(), |a| {
        if let NpyData::F64(v) = &mut array(a, "ee_quat_in_world").data {
            v[3] = 3.0;
        }
    });
    expect_invalid(d.path(), "demo_0000.npz", "ee_quat_in_world", "unit quaternion");
}

#[test]
fn truncated_demo_file() {
    let d = dataset();
    let p = d.path().join("demo_0000.npz");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let err = DemoDataset::load(d.path()).unwrap_err();
    assert!(err.to_string().contains("demo_0000.npz"), "{err}");
    assert!(matches!(err, Error::Invalid { .. }), "{err}");
}

#[test]
fn corrupt_manifest() {
    let d = dataset();
    let p = d.path().join(MANIFEST_FILE);
    std::fs::write(&p, "format = \"kisgmm-demos\"\nversion = 1\ncontrol_hz = \"fast\"\n").unwrap();
    let err = DemoDataset::load(d.path()).unwrap_err();
    assert!(matches!(err, Error::Invalid { .. }), "{err}");
    assert!(err.to_string().contains(MANIFEST_FILE), "{err}");

    let d = dataset();
    let p = d.path().join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("control_hz = 30.0", "control_hz = -30.0");
    std::fs::write(&p, text).unwrap();
    expect_invalid(d.path(), MANIFEST_FILE, "control_hz", "positive");

    let d = dataset();
    let p = d.path().join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("version = 1", "version = 7");
    std::fs::write(&p, text).unwrap();
    expect_invalid(d.path(), MANIFEST_FILE, "version", "not supported");

    let d = dataset();
    let p = d.path().join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&p).unwrap();
    let text = text.replacen("units = \"m\"", "units = \"mm\"", 1);
    std::fs::write(&p, text).unwrap();
    let err = DemoDataset::load(d.path()).unwrap_err();
    assert!(err.field().is_some_and(|f| f.starts_with("arrays.")), "{err}");
}

#[test]
fn listed_demo_file_missing() {
    let d = dataset();
    std::fs::remove_file(d.path().join("demo_0000.npz")).unwrap();
    let err = DemoDataset::load(d.path()).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err}");
    assert!(err.to_string().contains("demo_0000.npz"), "{err}");
}

#[test]
fn an_invalid_demo_is_refused_and_the_dataset_is_untouched() {
    let d = dataset();
    let manifest_before = std::fs::read(d.path().join(MANIFEST_FILE)).unwrap();
    let (info, mut demos) = demos_with_images(1, 6, 8, 10);
    demos[0].ee_pos_in_world[3][1] = f64::INFINITY;
    let mut w = DatasetWriter::open_or_create(d.path(), info).unwrap();
    let err = w.append(&demos[0]).unwrap_err();
    assert_eq!(err.field(), Some("ee_pos_in_world"), "{err}");
    assert_eq!(std::fs::read(d.path().join(MANIFEST_FILE)).unwrap(), manifest_before);
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 2, "no new file");
    assert_eq!(DemoDataset::load(d.path()).unwrap().demos.len(), 1);
}

#[test]
fn malformed_skill_files() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("skill.json");
    std::fs::write(&p, "{not json").unwrap();
    assert_eq!(Skill::load(&p).unwrap_err().field(), Some("file"));
    std::fs::write(&p, r#"{"format": "something-else", "version": 1}"#).unwrap();
    assert_eq!(Skill::load(&p).unwrap_err().field(), Some("format"));
    std::fs::write(&p, r#"{"format": "kisgmm-skill", "version": 99}"#).unwrap();
    assert_eq!(Skill::load(&p).unwrap_err().field(), Some("version"));
    std::fs::write(&p, r#"{"format": "kisgmm-skill", "version": 1, "name": "x"}"#).unwrap();
    assert_eq!(Skill::load(&p).unwrap_err().field(), Some("ref_point_in_world"));
    let err = Skill::load(&dir.path().join("absent.json")).unwrap_err();
    assert!(matches!(err, Error::Io { .. }) && err.to_string().contains("absent.json"));
}
