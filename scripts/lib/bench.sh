# shellcheck shell=bash
# Helpers for scripts/bench.d/*: the machine description and appending a result to docs/benchmarks.md.

# One line naming the machine: CPU model, cores, memory, kernel, and the load when the benchmark started.
wit_machine() {
    local cpu mem features
    cpu=$(grep -m1 'model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2- | sed 's/^ *//')
    mem=$(awk '/MemTotal/ {printf "%.0f GiB", $2/1048576}' /proc/meminfo 2>/dev/null)
    # The CPU features the model engines are chosen by (vision::engine), and the switch that hides some.
    features=$(grep -m1 '^flags' /proc/cpuinfo 2>/dev/null | tr ' ' '\n' |
        grep -xE 'avx2|fma|avx512f|avx512_bf16|avx512_vnni|avx_vnni|amx_tile|amx_bf16|amx_int8' | tr '\n' ' ')
    printf '%s (%s), %s cores, %s, Linux %s, load average %s' "${cpu:-unknown CPU}" "${features% }" "$(nproc)" \
        "${mem:-? GiB}" "$(uname -r)" "$(cut -d' ' -f1-3 /proc/loadavg)"
    [[ -z ${WHATISTHIS_CPU_FEATURES:-} ]] || printf '; engine selection limited to WHATISTHIS_CPU_FEATURES=%s' \
        "$WHATISTHIS_CPU_FEATURES"
}

# wit_record TITLE FILE: appends FILE (a markdown fragment) under a dated heading to docs/benchmarks.md.
wit_record() {
    local title=$1 body=$2 doc
    doc="$(wit_repo_root)/docs/benchmarks.md"
    [[ -f "$doc" ]] || printf '# Benchmarks\n\nAppended by `scripts/bench NAME`; newest last.\n' >"$doc"
    {
        printf '\n## %s — %s\n\n' "$title" "$(date -u '+%Y-%m-%d %H:%M UTC')"
        printf 'Machine: %s.\n\n' "$(wit_machine)"
        cat "$body"
    } >>"$doc"
    wit_log "appended to docs/benchmarks.md"
}
