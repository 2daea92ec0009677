//! Where the neural networks run: CUDA when a GPU is present, the CPU otherwise.
use tch::Device;

/// The device for networks: the first CUDA device if libtorch sees one, else the CPU.
/// `KISGMM_DEVICE=cpu` forces the CPU.
pub fn compute_device() -> Device {
    match std::env::var("KISGMM_DEVICE").as_deref() {
        Ok("cpu") => Device::Cpu,
        _ => Device::cuda_if_available(),
    }
}

static TORCH_SEED_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs `init` with libtorch's global generator seeded, holding a lock so that networks built
/// on other threads at the same time cannot draw from it in between: the same seed gives the
/// same weights. Everything else in the engine draws its randomness from its own generators.
pub(crate) fn with_torch_seed<T>(seed: u64, init: impl FnOnce() -> T) -> T {
    let _guard = TORCH_SEED_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(seed as i64);
    init()
}

/// One line about the libtorch in use, for `kisgmm info` and run manifests. It names what
/// KEY's `precision = "auto"` (the shipped configs' setting) computes in on this machine: a
/// full Table 1 on an AVX512-BF16 instance (bf16) and the published f32 run differ in their
/// KEY cells, so a manifest has to say which it was.
pub fn torch_summary() -> String {
    let device = compute_device();
    let auto = match super::KeypointPrecision::Auto.resolve(device) {
        super::KeypointPrecision::Bf16 => "bf16",
        _ => "f32",
    };
    format!(
        "libtorch from PyTorch 2.11 (tch 0.24 builds against no other), {} CUDA devices, networks on {:?}, {} CPU threads, KEY's auto precision {auto}",
        tch::Cuda::device_count(),
        device,
        tch::get_num_threads()
    )
}

#[cfg(test)]
mod tests {
    use tch::{Kind, Tensor};

    use super::*;

    #[test]
    fn tensor_matmul_runs_on_libtorch() {
        let device = compute_device();
        let a = Tensor::from_slice(&[1.0f64, 2.0, 3.0, 4.0])
            .reshape([2, 2])
            .to_device(device);
        let b = Tensor::from_slice(&[5.0f64, 6.0, 7.0, 8.0])
            .reshape([2, 2])
            .to_device(device);
        let c = a.matmul(&b).to_device(Device::Cpu);
        let got: Vec<f64> = Vec::<f64>::try_from(c.flatten(0, -1)).unwrap();
        assert_eq!(got, vec![19.0, 22.0, 43.0, 50.0]);
        let s = Tensor::randn([1000], (Kind::Float, device)).square().mean(Kind::Float);
        let s = s.double_value(&[]);
        assert!((s - 1.0).abs() < 0.2, "mean of squared standard normals: {s}");
    }
}
