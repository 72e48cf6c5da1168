//! The runtime's C ABI packaged as a static library: link
//! `libswarmpilot_ffi.a` and include `runtime/include/swarmpilot.h`.
//!
//! On a bare-metal target (`target_os = "none"`) the library is `no_std`
//! and brings a panic handler that halts (the runtime itself never panics
//! on any input; this only satisfies the linker).
#![cfg_attr(target_os = "none", no_std)]

pub use swarmpilot_runtime::capi::*;

#[cfg(target_os = "none")]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {}
}
