//! The benchmarks, one module each; every module's `run(args)` measures and returns the [`crate::record::Run`].

pub mod blackboard;
pub mod memory;
pub mod perception;
