//! Reading an `.rrd` back with rerun's own decoder, for the tests that write recordings.
// Each test binary that includes it uses some of these.
#![allow(dead_code)]
use std::collections::BTreeSet;

use rerun::external::re_log_encoding::DecoderApp;
use rerun::log::{Chunk, LogMsg};

/// Every chunk of an `.rrd` file, decoded by rerun.
pub fn read_chunks(path: &std::path::Path) -> Vec<Chunk> {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut chunks = Vec::new();
    for msg in DecoderApp::decode_eager(file).unwrap() {
        if let LogMsg::ArrowMsg(_, arrow) = msg.unwrap() {
            chunks.push(Chunk::from_arrow_msg(&arrow).unwrap());
        }
    }
    chunks
}

/// Every entity path of a recording, checked to hold each of `wanted`.
pub fn entities_holding(chunks: &[Chunk], wanted: &[&str]) -> BTreeSet<String> {
    let entities: BTreeSet<String> = chunks.iter().map(|c| c.entity_path().to_string()).collect();
    for e in wanted {
        assert!(entities.contains(&format!("/{e}")), "{e} missing from {entities:?}");
    }
    entities
}

/// The values of one entity's component, in the order of `timeline` (with their times).
pub fn column<const N: usize>(
    chunks: &[Chunk],
    entity: &str,
    timeline: &'static str,
    component: rerun::ComponentIdentifier,
) -> Vec<(i64, Vec<[f32; N]>)> {
    let mut out = Vec::new();
    for c in chunks
        .iter()
        .filter(|c| c.entity_path().to_string() == format!("/{entity}"))
    {
        let times = c
            .iter_component_indices(timeline.into(), component)
            .map(|(t, _)| t.as_i64());
        let values = c.iter_slices::<[f32; N]>(component).map(|s| s.to_vec());
        out.extend(times.zip(values));
    }
    out.sort_by_key(|(t, _)| *t);
    out
}

/// The episodes the hand was logged in (each kept episode, on the `episode` timeline).
pub fn hand_episodes(chunks: &[Chunk]) -> BTreeSet<i64> {
    use kisgmm_session::rerun_paths as paths;
    let pos = rerun::Points3D::descriptor_positions().component;
    column::<3>(chunks, paths::HAND, paths::EPISODE, pos)
        .into_iter()
        .map(|(t, _)| t)
        .collect()
}
