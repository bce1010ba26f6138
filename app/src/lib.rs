//! timtam studio: the desktop app ([`studio`]) and the `timtam` command line ([`cli`]),
//! both thin shells over `timtam-core`.

mod bench;
pub mod cli;
mod export;
pub mod studio;
