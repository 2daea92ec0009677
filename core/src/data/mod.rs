//! What the engine keeps on disk: NumPy arrays and archives, demonstration datasets,
//! checkpoints with their pointers, crash-safe writes, and TOML configs read with errors
//! that name the key.
pub(crate) mod checkpoint;
pub(crate) mod dataset;
pub(crate) mod fsio;
pub(crate) mod npy;
pub(crate) mod toml_file;

pub use checkpoint::{
    Checkpoint, CheckpointPointer, CheckpointTensor, RngState, copy_checkpoint, read_checkpoint, read_checkpoint_state,
    read_pointer, write_checkpoint, write_pointer,
};
pub use dataset::{
    ARRAYS, ArraySpec, DATASET_FORMAT, DATASET_VERSION, DatasetInfo, DatasetSummary, DatasetWriter, Demo, DemoDataset,
    DemoOrigin, MANIFEST_FILE, MIN_DEMO_STEPS, MarkedRefPoint, OperatorInput, TrashedDemo, WristFrames,
};
pub use fsio::{write_atomic, write_bytes_atomic};
pub use npy::{
    Dtype, NpyArray, NpyData, read_npy, read_npy_matrix_f64, read_npz_file, write_npy, write_npy_matrix_f64,
    write_npz_file,
};
pub use toml_file::{load_toml, toml_error_key};
