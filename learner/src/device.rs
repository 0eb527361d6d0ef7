//! Choosing where the learner runs. libtorch's CUDA backend lives in `libtorch_cuda.so`, which nothing
//! references directly (the linker drops it), so it is loaded by hand at start-up before asking for CUDA.

use serde::{Deserialize, Serialize};
use tch::Device;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum DeviceChoice {
    /// CUDA when a GPU and libtorch's CUDA libraries are present, the CPU otherwise.
    Auto,
    Cpu,
    Cuda,
}

/// Resolves the choice to a device; `cuda` fails with the reason when CUDA cannot be used.
pub fn select(choice: DeviceChoice) -> Result<Device, String> {
    if choice == DeviceChoice::Cpu {
        return Ok(Device::Cpu);
    }
    let reason = match load_cuda_backend() {
        Err(e) => e,
        Ok(()) if tch::Cuda::is_available() => return Ok(Device::Cuda(0)),
        Ok(()) => "libtorch_cuda loaded, but no CUDA device is visible".to_owned(),
    };
    match choice {
        DeviceChoice::Cuda => Err(format!("--device cuda: {reason}")),
        _ => {
            tracing::info!(reason, "using the CPU");
            Ok(Device::Cpu)
        }
    }
}

fn load_cuda_backend() -> Result<(), String> {
    let name = c"libtorch_cuda.so";
    // SAFETY: dlopen with a valid NUL-terminated name; the handle is kept for the process's lifetime.
    let handle = unsafe { libc::dlopen(name.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL) };
    if handle.is_null() {
        // SAFETY: dlerror returns a thread-local, NUL-terminated message or null.
        let msg = unsafe { libc::dlerror() };
        let msg = if msg.is_null() {
            "unknown error".to_owned()
        } else {
            // SAFETY: non-null dlerror results are valid C strings until the next dl* call.
            unsafe { std::ffi::CStr::from_ptr(msg) }.to_string_lossy().into_owned()
        };
        return Err(format!("cannot load libtorch_cuda.so ({msg}); scripts/setup.sh installs only what the CPU needs"));
    }
    Ok(())
}
