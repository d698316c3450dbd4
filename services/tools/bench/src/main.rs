//! The benchmark runner.

mod benches;
mod machine;
mod record;

fn main() -> anyhow::Result<()> {
    let _ = (machine::describe, benches::memory::run, benches::blackboard::run, benches::perception::run);
    Ok(())
}
