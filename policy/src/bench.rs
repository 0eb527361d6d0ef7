//! What the benchmarks share: policy snapshots with random weights, and the machine they ran on.

use contract::{Architecture, NamedTensor, PolicySnapshot};
use tasks::rng::SplitMix64;

/// A snapshot of `arch` with seeded random weights (scaled like a trained net's, roughly unit gain).
pub fn random_snapshot(arch: Architecture, seed: u64) -> PolicySnapshot {
    let mut rng = SplitMix64::new(seed);
    let tensors = arch
        .tensor_shapes()
        .into_iter()
        .map(|(name, shape)| {
            let fan_in = shape.get(1..).map_or(1, |s| s.iter().product::<usize>().max(1));
            let k = 1.0 / (fan_in as f64).sqrt();
            let n = shape.iter().product();
            NamedTensor { name, shape, data: (0..n).map(|_| rng.uniform(-k, k) as f32).collect() }
        })
        .collect();
    PolicySnapshot { version: 1, learner_step: 0, arch, tensors }
}

/// A one-line description of the machine: CPU model, logical cores, OS.
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0);
    format!("{cpu}, {cores} logical cores, {} {}", std::env::consts::OS, std::env::consts::ARCH)
}
