//! timtam studio: the desktop app ([`studio`]) and the `timtam` command line ([`cli`]),
//! both thin shells over `timtam-core`.

pub mod cli;
pub mod studio;
