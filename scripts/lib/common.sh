# shellcheck shell=bash
# Shared helpers for the project's shell scripts. Source it; it defines functions and changes nothing else
# (no `set` options, no traps), so each script keeps its own `set -euo pipefail`.
#
#   source "$(dirname "${BASH_SOURCE[0]}")/lib/common.sh"
#   WIT_LOG_TAG=my-script          # prefix of log lines, default: the script's file name
#   wit_log "doing X"              # "[my-script] doing X" on stderr
#   wit_die "what went wrong"      # "[my-script] error: ..." on stderr, exit 1
#   wit_cache_dir                  # prints the project cache directory (same rule as shared::paths::cache_dir)
#   wit_sha256 FILE                # prints FILE's sha256
#   wit_need_cmd CMD "hint"        # dies with the hint when CMD is not on PATH

# Log prefix; a script may set WIT_LOG_TAG before logging.
: "${WIT_LOG_TAG:=$(basename -- "${0:-script}")}"

wit_log() {
    printf '[%s] %s\n' "$WIT_LOG_TAG" "$*" >&2
}

wit_warn() {
    printf '[%s] warning: %s\n' "$WIT_LOG_TAG" "$*" >&2
}

wit_die() {
    printf '[%s] error: %s\n' "$WIT_LOG_TAG" "$*" >&2
    exit 1
}

# The project cache directory. Must stay in step with shared/src/paths.rs: $WHATISTHIS_CACHE, else
# $XDG_CACHE_HOME/whatisthis, else ~/.cache/whatisthis, else /tmp/whatisthis-cache.
wit_cache_dir() {
    if [[ -n "${WHATISTHIS_CACHE:-}" ]]; then
        printf '%s\n' "$WHATISTHIS_CACHE"
    elif [[ -n "${XDG_CACHE_HOME:-}" ]]; then
        printf '%s\n' "$XDG_CACHE_HOME/whatisthis"
    elif [[ -n "${HOME:-}" ]]; then
        printf '%s\n' "$HOME/.cache/whatisthis"
    else
        printf '%s\n' "/tmp/whatisthis-cache"
    fi
}

# The repository root (the folder above scripts/).
wit_repo_root() {
    (cd -- "$(dirname -- "${BASH_SOURCE[0]}")/../.." && pwd)
}

wit_need_cmd() {
    command -v "$1" >/dev/null 2>&1 || wit_die "'$1' is not installed${2:+: $2}"
}

wit_sha256() {
    if command -v sha256sum >/dev/null 2>&1; then
        sha256sum -- "$1" | cut -d' ' -f1
    else
        shasum -a 256 -- "$1" | cut -d' ' -f1
    fi
}

# Human-readable duration of N seconds.
wit_duration() {
    local s=$1
    if ((s >= 60)); then printf '%dm%02ds' $((s / 60)) $((s % 60)); else printf '%ds' "$s"; fi
}
