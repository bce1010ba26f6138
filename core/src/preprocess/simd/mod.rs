//! The preprocessing's vector kernels (x86-64: AVX2, AVX-512) and the safe entry points
//! that choose them at run time ([`crate::cpu::features`]; `TIMTAM_SCALAR=1` forces the
//! scalar code): the warp's in [`mod@warp`], the patch normalisation's in [`mod@normalise`].
//! Each kernel does the same operations in the same order as its scalar counterpart in
//! [`super::warp`] or [`super::normalise`], except the bilinear gather, which fuses its
//! multiply-adds (see [`gather_row_head`]); the tests beside each call both directly and
//! compare.

mod normalise;
mod warp;

pub(super) use normalise::{normalise, output_row_head, prefix_row_head};
pub(super) use warp::{
    gather_row_head, lookup_points_head, lookup_row_head, project_pinhole_points,
    project_pinhole_row,
};

/// Says that a vector kernel is not tested on this processor.
#[cfg(all(test, target_arch = "x86_64"))]
fn skip(what: &str) {
    eprintln!("{what}: the processor lacks the instructions; the vector kernel is not tested here");
}
