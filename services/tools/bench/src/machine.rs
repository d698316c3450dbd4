//! One line naming the machine a benchmark ran on, and its short form for the summary table.

// The features the model engines are chosen by are vision's own list, so the line names exactly what the
// selection saw.
use vision::engine::{CPU_FEATURES_ENV, SELECTION_FEATURES};

/// CPU model, the CPU features the model engines are chosen by, cores, memory, kernel and the load now; and the
/// `WHATISTHIS_CPU_FEATURES` switch when it is set, since it changes which engine a model runs on.
pub fn describe() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        cpuinfo
            .lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == name))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_owned())
    };
    let cpu = field("model name").unwrap_or_else(|| "unknown CPU".into());
    let flags = field("flags").unwrap_or_default();
    let features: Vec<&str> = flags
        .split_whitespace()
        .filter(|f| SELECTION_FEATURES.contains(f))
        .collect();
    let cores = std::thread::available_parallelism().map_or(0, usize::from);
    let memory = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find(|l| l.starts_with("MemTotal"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kib| kib.parse::<f64>().ok())
        })
        .map_or_else(
            || "? GiB".into(),
            |kib| format!("{:.0} GiB", kib / 1_048_576.0),
        );
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|s| s.trim().to_owned())
        .unwrap_or_else(|_| "?".into());
    let mut line = format!(
        "{cpu} ({}), {cores} cores, {memory}, Linux {kernel}, load average {}",
        features.join(" "),
        crate::repo::load_average()
    );
    if let Some(limit) = std::env::var(CPU_FEATURES_ENV)
        .ok()
        .filter(|v| !v.is_empty())
    {
        line.push_str(&format!(
            "; engine selection limited to {CPU_FEATURES_ENV}={limit}"
        ));
    }
    line
}

/// "AMD EPYC, 2 cores" from a [`describe`] line: what tells two machines of the summary apart.
pub fn short(machine: &str) -> String {
    // The features follow the model as " (fma avx2)"; a model's own "(R)" has no space before it.
    let model_end = [machine.find(','), machine.find(" (")]
        .into_iter()
        .flatten()
        .min()
        .unwrap_or(machine.len());
    let model = machine[..model_end].trim();
    let cores = machine
        .split(',')
        .map(str::trim)
        .find(|part| part.ends_with(" cores"));
    match cores {
        Some(cores) => format!("{model}, {cores}"),
        None => model.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_keeps_the_model_and_the_cores() {
        let line = "AMD EPYC (fma avx2), 2 cores, 24 GiB, Linux 6.18.44-fc-v2771, load average 2.77 2.88 2.98";
        assert_eq!(short(line), "AMD EPYC, 2 cores");
        let old = "Intel(R) Xeon(R) Processor, 2 cores, 24 GiB, Linux 6.18.44-fc-v1782";
        assert_eq!(short(old), "Intel(R) Xeon(R) Processor, 2 cores");
    }

    #[test]
    fn describe_names_cores_and_load() {
        let line = describe();
        assert!(line.contains(" cores, "), "{line}");
        assert!(line.contains("load average"), "{line}");
    }
}
