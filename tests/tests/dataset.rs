//! The demo dataset format: round trip, interoperability with numpy, appends, crash safety.
use std::process::Command;

use kisgmm_core::{DatasetWriter, DemoDataset, DemoOrigin, MANIFEST_FILE, OperatorInput};
use kisgmm_tests::{demos_with_images, python_with_numpy};

#[test]
fn dataset_round_trip_keeps_every_array() {
    let dir = tempfile::tempdir().unwrap();
    let (info, demos) = demos_with_images(3, 12, 16, 1);
    let mut w = DatasetWriter::open_or_create(dir.path(), info.clone()).unwrap();
    for d in &demos {
        w.append(d).unwrap();
    }
    let loaded = DemoDataset::load(dir.path()).unwrap();
    assert_eq!(loaded.info, info);
    assert_eq!(loaded.demos, demos);
}

#[test]
fn appending_keeps_the_demos_already_there() {
    let dir = tempfile::tempdir().unwrap();
    let (info, demos) = demos_with_images(4, 6, 8, 2);
    {
        let mut w = DatasetWriter::open_or_create(dir.path(), info.clone()).unwrap();
        w.append(&demos[0]).unwrap();
        w.append(&demos[1]).unwrap();
    }
    let before = std::fs::read(dir.path().join("demo_0000.npz")).unwrap();
    {
        let mut w = DatasetWriter::open_or_create(dir.path(), info.clone()).unwrap();
        assert_eq!(w.len(), 2);
        w.append(&demos[2]).unwrap();
        w.append(&demos[3]).unwrap();
    }
    assert_eq!(std::fs::read(dir.path().join("demo_0000.npz")).unwrap(), before);
    let loaded = DemoDataset::load(dir.path()).unwrap();
    assert_eq!(loaded.demos, demos);
}

#[test]
fn an_operators_demo_keeps_its_episode_seed_and_desk_pose_through_trash_and_restore() {
    let dir = tempfile::tempdir().unwrap();
    let (info, demos) = demos_with_images(3, 6, 8, 4);
    let origin = DemoOrigin {
        input: OperatorInput::Teleop,
        episode_seed: Some(41),
        desk_offset_m: [0.05, -0.02],
        desk_yaw_rad: 0.0,
    };
    let mut w = DatasetWriter::open_or_create(dir.path(), info).unwrap();
    w.append(&demos[0]).unwrap();
    w.append_with_origin(&demos[1], origin.clone()).unwrap();
    let loaded = DemoDataset::load(dir.path()).unwrap();
    assert_eq!(loaded.origins, vec![None, Some(origin.clone())]);
    let manifest = std::fs::read_to_string(dir.path().join(MANIFEST_FILE)).unwrap();
    assert!(manifest.contains("[origins.\"demo_0001.npz\"]"), "{manifest}");
    assert!(manifest.contains("episode_seed = 41"), "{manifest}");
    assert!(manifest.contains("input = \"teleop\""), "{manifest}");

    // Trashed, the demo takes its origin along; restored, it brings it back.
    let t = w.trash("demo_0001.npz").unwrap();
    assert_eq!(DemoDataset::load(dir.path()).unwrap().origins, vec![None]);
    w.restore(&t).unwrap();
    assert_eq!(DemoDataset::load(dir.path()).unwrap().origins, vec![None, Some(origin)]);

    // An origin for a demo the manifest does not list is refused, naming the key.
    let manifest = std::fs::read_to_string(dir.path().join(MANIFEST_FILE)).unwrap();
    let bad = manifest.replace("[origins.\"demo_0001.npz\"]", "[origins.\"demo_0009.npz\"]");
    std::fs::write(dir.path().join(MANIFEST_FILE), bad).unwrap();
    let e = DemoDataset::load(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("manifest.toml") && e.contains("origins.\"demo_0009.npz\"") && e.contains("does not list"),
        "{e}"
    );
    let nan = manifest.replace("desk_yaw_rad = 0.0", "desk_yaw_rad = nan");
    std::fs::write(dir.path().join(MANIFEST_FILE), nan).unwrap();
    let e = DemoDataset::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("origins.\"demo_0001.npz\".desk_yaw_rad"), "{e}");
}

#[test]
fn a_demo_file_left_out_of_the_manifest_is_never_overwritten() {
    // A crash between writing a demo and the manifest leaves an unlisted file behind.
    let dir = tempfile::tempdir().unwrap();
    let (info, demos) = demos_with_images(2, 4, 4, 3);
    let mut w = DatasetWriter::open_or_create(dir.path(), info.clone()).unwrap();
    w.append(&demos[0]).unwrap();
    std::fs::write(dir.path().join("demo_0001.npz"), b"orphan").unwrap();
    let written = w.append(&demos[1]).unwrap();
    assert!(written.ends_with("demo_0002.npz"), "{}", written.display());
    assert_eq!(std::fs::read(dir.path().join("demo_0001.npz")).unwrap(), b"orphan");
    assert_eq!(DemoDataset::load(dir.path()).unwrap().demos.len(), 2);
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.unwrap().file_name().into_string().ok())
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn numpy_load_reads_every_array_with_its_dtype_and_shape() {
    let dir = tempfile::tempdir().unwrap();
    let (info, demos) = demos_with_images(1, 12, 16, 4);
    let mut w = DatasetWriter::open_or_create(dir.path(), info).unwrap();
    let path = w.append(&demos[0]).unwrap();
    let (python, pythonpath) = python_with_numpy();
    let script = r#"
import sys, numpy as np
z = np.load(sys.argv[1])
for k in sorted(z.files):
    a = z[k]
    print(k, a.dtype, list(a.shape), repr(float(a.reshape(-1)[-1])))
"#;
    let mut cmd = Command::new(python);
    cmd.args(["-c", script]).arg(&path);
    if let Some(p) = pythonpath {
        cmd.env("PYTHONPATH", p);
    }
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let d = &demos[0];
    let n = d.len();
    let wr = d.wrist.as_ref().unwrap();
    let want = [
        format!("depth_m float32 [{n}, 12, 16] {:?}", *wr.depth_m.last().unwrap() as f64),
        format!("ee_pos_in_world float64 [{n}, 3] {:?}", d.ee_pos_in_world[n - 1][2]),
        format!("ee_quat_in_world float64 [{n}, 4] {:?}", 1.0),
        format!("gripper_width_m float64 [{n}] {:?}", d.gripper_width_m[n - 1]),
        format!("joint_pos_rad float64 [{n}, 7] {:?}", *d.joint_pos_rad.last().unwrap()),
        format!("ref_point_in_world float64 [3] {:?}", d.ref_point_in_world[2]),
        format!("rgb uint8 [{n}, 12, 16, 3] {:?}", *wr.rgb.last().unwrap() as f64),
        format!("t_secs float64 [{n}] {:?}", d.t_secs[n - 1]),
        format!("world_from_camera float64 [{n}, 4, 4] {:?}", 1.0),
    ];
    let got: Vec<&str> = text.lines().collect();
    assert_eq!(got, want.iter().map(String::as_str).collect::<Vec<_>>());
}

#[test]
fn manifest_documents_frames_and_units() {
    let dir = tempfile::tempdir().unwrap();
    let (info, demos) = demos_with_images(1, 4, 4, 5);
    DatasetWriter::open_or_create(dir.path(), info)
        .unwrap()
        .append(&demos[0])
        .unwrap();
    let text = std::fs::read_to_string(dir.path().join(MANIFEST_FILE)).unwrap();
    for needle in [
        "control_hz = 30.0",
        "[camera]",
        "[arrays.ee_pos_in_world]",
        "units = \"m\"",
        "frame = \"world\"",
        "fx = ",
    ] {
        assert!(text.contains(needle), "manifest lacks {needle}:\n{text}");
    }
}
