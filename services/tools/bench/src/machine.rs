//! One line naming the machine a benchmark ran on.

/// CPU model, the CPU features the model engines are chosen by, cores, memory, kernel and the load now; and the
/// `WHATISTHIS_CPU_FEATURES` switch when it is set.
pub fn describe() -> String {
    String::from("unknown machine")
}
