//! Which vector instructions the pixel loops may use: what the processor has, unless the
//! environment variable `TIMTAM_SCALAR` is set (to anything but `0`), which makes every
//! kernel take its scalar path. The vector kernels give the same bytes as the scalar
//! code (each is tested against it directly); the switch lets a whole run, or the
//! whole test suite, check that on one machine. [`compiled_for_vectors`] runs plain
//! loops compiled for the widest set, for code that needs no kernel of its own.

use std::sync::OnceLock;

/// The instruction sets the kernels use, as detected once (and switched off together
/// by `TIMTAM_SCALAR`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Features {
    pub avx2: bool,
    pub fma: bool,
    pub avx512f: bool,
    /// AVX-512BW with AVX-512VL (its byte and word instructions on 256-bit vectors too).
    pub avx512bw: bool,
}

impl Features {
    /// What the processor has, whatever `TIMTAM_SCALAR` says (for tests that call a
    /// vector kernel directly).
    pub fn detected() -> Features {
        #[cfg(target_arch = "x86_64")]
        {
            Features {
                avx2: std::arch::is_x86_feature_detected!("avx2"),
                fma: std::arch::is_x86_feature_detected!("fma"),
                avx512f: std::arch::is_x86_feature_detected!("avx512f"),
                avx512bw: std::arch::is_x86_feature_detected!("avx512bw")
                    && std::arch::is_x86_feature_detected!("avx512vl"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            Features::default()
        }
    }

    /// AVX2 with FMA (the warp and the accordance kernels need both).
    pub fn avx2_fma(&self) -> bool {
        self.avx2 && self.fma
    }
}

/// Whether `TIMTAM_SCALAR` asks for the scalar code everywhere.
pub fn scalar_forced() -> bool {
    static FORCED: OnceLock<bool> = OnceLock::new();
    *FORCED.get_or_init(|| {
        std::env::var_os("TIMTAM_SCALAR").is_some_and(|v| !v.is_empty() && v != "0")
    })
}

/// The instruction sets the kernels may use in this process.
pub fn features() -> Features {
    static FEATURES: OnceLock<Features> = OnceLock::new();
    *FEATURES.get_or_init(|| {
        if scalar_forced() {
            Features::default()
        } else {
            Features::detected()
        }
    })
}

/// A one-line description for benchmarks and reports: `avx512f avx2 fma`, `scalar
/// (TIMTAM_SCALAR)` or `scalar`.
pub fn describe() -> String {
    let f = features();
    if scalar_forced() {
        return "scalar (TIMTAM_SCALAR)".into();
    }
    let names: Vec<&str> = [
        (f.avx512f, "avx512f"),
        (f.avx512bw, "avx512bw"),
        (f.avx2, "avx2"),
        (f.fma, "fma"),
    ]
    .into_iter()
    .filter_map(|(on, name)| on.then_some(name))
    .collect();
    if names.is_empty() {
        "scalar".into()
    } else {
        names.join(" ")
    }
}

/// Runs `f`, compiled for AVX2 where the processor has it (and `TIMTAM_SCALAR` is not
/// set), so that the plain loops inlined into it (`#[inline(always)]`, closures marked
/// so) are vectorised eight `f32` or four `f64` wide. Only the width changes: without
/// fused multiply-adds and with the loops' own order of additions, the results are the
/// plain build's bit for bit.
#[inline]
pub fn compiled_for_vectors<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if features().avx2 {
        // SAFETY: the processor has AVX2 (detected by `features`).
        #[allow(unsafe_code)]
        return unsafe { compiled_for_avx2(f) };
    }
    f()
}

/// # Safety
/// The processor must have AVX2.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
#[target_feature(enable = "avx2")]
unsafe fn compiled_for_avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}
