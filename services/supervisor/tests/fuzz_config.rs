//! Fuzz target of the process-set file: `supervisor::config::parse` is what `supervisor check`, `up` and every
//! restart read a user's TOML through, so no text may panic it, and a process set it accepts must be one the
//! supervisor can run without overflowing a deadline (issue 18, row 9). `CommandSpec::parse`, the parser of
//! `swap --with 'SPEC'`, is fuzzed beside it. Cases: `PROPTEST_CASES` (256 by default; `scripts/fuzz` runs
//! 1,000,000).

use std::path::Path;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use supervisor::command_line::CommandSpec;
use supervisor::config::{self, ProcessSet, MAX_RESTARTS, MAX_SECONDS};

/// The shipped process set, mutated line by line below.
const SHIPPED: &str = include_str!("../../../config/whatisthis.toml");

/// A TOML string literal holding `s` exactly.
fn toml_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04X}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// A TOML float literal for `x`, the forms TOML has for NaN and the infinities included.
fn toml_float(x: f64) -> String {
    if x.is_nan() {
        "nan".into()
    } else if x.is_infinite() {
        if x > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{x:?}")
    }
}

/// A value for a duration, a count or anything else: mostly sensible, often absurd, sometimes the wrong type.
fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        8 => (0.0f64..100.0).prop_map(toml_float),
        2 => proptest::sample::select(vec![
            "1e30", "1e19", "-1", "0", "86400", "86400.0001", "nan", "-inf", "+inf", "-0.0", "5e-324",
            "18446744073709551615", "9223372036854775807", "-9223372036854775808", "4294967295",
            "100001", "1_000", "0x10", "true", "\"3\"", "[]", "{}", "[1, 2]", "1979-05-27T07:32:00Z",
        ])
        .prop_map(str::to_owned),
        1 => any::<f64>().prop_map(toml_float),
        1 => any::<i64>().prop_map(|i| i.to_string()),
    ]
}

/// Strings as a process set holds them, with the expansions `command_line::expand` performs, and some it must refuse.
fn text() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => "[a-z][a-z0-9_-]{0,10}",
        1 => proptest::sample::select(vec![
            "${HOME}", "${UNSET_FUZZ_VAR}", "${UNSET_FUZZ_VAR:-x}", "${", "${}", "${=}", "${A=B}",
            "${\u{0}}", "~", "~/x", "~user", "a/*.wav", "wav:/nonexistent/*.wav", "", " ", "blackboardd",
            "target/release/blackboardd",
        ])
        .prop_map(str::to_owned),
        1 => any::<String>(),
        1 => "x{40,60}",
    ]
}

/// A value for a count (`max_restarts`, a u32): mostly one, sometimes out of range or not an integer.
fn count() -> impl Strategy<Value = String> {
    prop_oneof![
        8 => (0u32..200).prop_map(|n| n.to_string()),
        1 => prop_oneof![Just(MAX_RESTARTS), Just(MAX_RESTARTS + 1), any::<u32>()].prop_map(|n| n.to_string()),
        1 => value(),
    ]
}

fn string_array() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => proptest::collection::vec(text(), 0..4),
        1 => proptest::collection::vec(text(), 0..300),
    ]
    .prop_map(|v| {
        format!(
            "[{}]",
            v.iter()
                .map(|s| toml_string(s))
                .collect::<Vec<_>>()
                .join(", ")
        )
    })
}

fn cpus() -> impl Strategy<Value = String> {
    prop_oneof![
        proptest::collection::vec(prop_oneof![0i64..4, any::<i64>()], 0..4),
        proptest::collection::vec(0i64..2, 0..2000),
    ]
    .prop_map(|v| format!("{v:?}"))
}

fn restart() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => Just("\"on-failure\"".to_owned()),
        3 => Just("\"always\"".to_owned()),
        3 => Just("\"never\"".to_owned()),
        1 => text().prop_map(|s| toml_string(&s)),
    ]
}

/// `key = value` lines, each key at most once (a repeated key is only TOML's error, which stops nothing
/// deeper), each present with probability `p`.
fn lines(
    fields: Vec<(&'static str, BoxedStrategy<String>)>,
    p: f64,
) -> impl Strategy<Value = Vec<String>> {
    fields
        .into_iter()
        .map(|(key, value)| {
            proptest::option::weighted(p, value)
                .prop_map(move |v| v.map(|v| format!("{key} = {v}")))
        })
        .collect::<Vec<_>>()
        .prop_map(|lines| lines.into_iter().flatten().collect())
}

fn policy_lines() -> impl Strategy<Value = Vec<String>> {
    lines(
        vec![
            ("restart", restart().boxed()),
            ("backoff_initial", value().boxed()),
            ("backoff_max", value().boxed()),
            ("min_uptime", value().boxed()),
            ("max_restarts", count().boxed()),
            ("window", value().boxed()),
        ],
        0.2,
    )
}

/// Agent names: a few the profiles can refer to, and others.
fn agent_name() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => proptest::sample::select(vec!["blackboardd", "camera", "listener"]).prop_map(str::to_owned),
        2 => "[a-z]{1,6}",
        1 => text(),
    ]
}

fn agent() -> impl Strategy<Value = String> {
    let env = (text(), text())
        .prop_map(|(k, v)| format!("{{ {} = {} }}", toml_string(&k), toml_string(&v)));
    let fields = lines(
        vec![
            ("args", string_array().boxed()),
            ("env", env.boxed()),
            ("daemon", any::<bool>().prop_map(|b| b.to_string()).boxed()),
            ("enabled", any::<bool>().prop_map(|b| b.to_string()).boxed()),
            ("cpus", cpus().boxed()),
        ],
        0.15,
    );
    // A field no process set has, now and then: refused by name.
    let unknown =
        proptest::option::weighted(0.03, value().prop_map(|v| format!("unknown_field = {v}")));
    (
        agent_name(),
        prop_oneof![3 => Just("blackboardd".to_owned()), 3 => "[a-z]{1,6}", 1 => text()],
        (fields, unknown).prop_map(|(mut f, u)| {
            f.extend(u);
            f
        }),
        policy_lines(),
    )
        .prop_map(|(name, binary, fields, policy)| {
            let mut s = format!(
                "[[agent]]\nname = {}\nbinary = {}\n",
                toml_string(&name),
                toml_string(&binary)
            );
            for line in fields.iter().chain(&policy) {
                s.push_str(line);
                s.push('\n');
            }
            s
        })
}

/// A whole process-set file: sections in the real file's shape with random values.
fn process_set() -> impl Strategy<Value = String> {
    let supervisor = lines(
        vec![
            ("stop_timeout", value().boxed()),
            ("ready_timeout", value().boxed()),
            ("log_dir", text().prop_map(|v| toml_string(&v)).boxed()),
            ("bin_dirs", string_array().boxed()),
        ],
        0.3,
    );
    let profile = (
        prop_oneof![Just("replay".to_owned()), "[a-z]{1,6}"],
        agent_name(),
        lines(
            vec![
                ("binary", text().prop_map(|v| toml_string(&v)).boxed()),
                ("args", string_array().boxed()),
                ("enabled", any::<bool>().prop_map(|b| b.to_string()).boxed()),
                ("cpus", cpus().boxed()),
            ],
            0.3,
        ),
    )
        .prop_map(|(p, agent, lines)| {
            format!(
                "[profiles.{p}.{}]\n{}\n",
                toml_string(&agent),
                lines.join("\n")
            )
        });
    (
        supervisor,
        policy_lines(),
        proptest::collection::vec(agent(), 0..5),
        proptest::collection::vec(profile, 0..2),
    )
        .prop_map(|(supervisor, defaults, agents, profiles)| {
            format!(
                "[supervisor]\n{}\n\n[defaults]\n{}\n\n{}\n{}",
                supervisor.join("\n"),
                defaults.join("\n"),
                agents.join("\n"),
                profiles.concat()
            )
        })
}

/// One edit of a line of the shipped file.
#[derive(Debug, Clone)]
enum Edit {
    /// The value after `=` replaced.
    Value(String),
    Delete,
    Duplicate,
    /// The line cut after this many bytes (at a character boundary).
    Cut(usize),
}

/// The shipped file with a few of its lines edited.
fn shipped_mutated() -> impl Strategy<Value = String> {
    let lines = SHIPPED.lines().count();
    let edit = prop_oneof![
        4 => value().prop_map(Edit::Value),
        1 => string_array().prop_map(Edit::Value),
        1 => Just(Edit::Delete),
        1 => Just(Edit::Duplicate),
        1 => any::<usize>().prop_map(Edit::Cut),
    ];
    proptest::collection::vec((0..lines, edit), 1..4).prop_map(|edits| {
        let mut lines: Vec<String> = SHIPPED.lines().map(str::to_owned).collect();
        for (at, edit) in edits {
            let at = at.min(lines.len().saturating_sub(1));
            let Some(line) = lines.get(at).cloned() else {
                continue;
            };
            match edit {
                Edit::Value(v) => {
                    if let Some((key, _)) = line.split_once('=') {
                        lines[at] = format!("{key}= {v}");
                    }
                }
                Edit::Delete => {
                    lines.remove(at);
                }
                Edit::Duplicate => lines.insert(at, line),
                Edit::Cut(n) => {
                    let mut n = n % (line.len() + 1);
                    while !line.is_char_boundary(n) {
                        n -= 1;
                    }
                    lines[at] = line[..n].to_owned();
                }
            }
        }
        lines.join("\n")
    })
}

/// Parses with and without the replay profile, as `supervisor check` and `up --replay` do.
fn parse_both(text: &str) -> Result<(), TestCaseError> {
    // The real supervisor has the domain in its environment; here it is written in, so no test sets a variable.
    let text = text.replace("${WHATISTHIS_DOMAIN}", "fuzz");
    for profile in [None, Some("replay")] {
        if let Ok(set) = config::parse(&text, Path::new("/fuzz/whatisthis.toml"), profile) {
            check_set(&set)?;
        }
    }
    Ok(())
}

/// An accepted process set is one the supervisor can run: every deadline it adds to the clock fits, each agent
/// is named plainly and once, and the daemon, if any, goes first.
fn check_set(set: &ProcessSet) -> Result<(), TestCaseError> {
    let day = Duration::from_secs_f64(MAX_SECONDS);
    let now = Instant::now();
    let s = &set.settings;
    for d in [s.stop_timeout, s.ready_timeout] {
        prop_assert!(d <= day && now.checked_add(d).is_some());
    }
    prop_assert!(!set.agents.is_empty());
    prop_assert!(set.agents.iter().filter(|a| a.daemon).count() <= 1);
    prop_assert!(
        set.agents.iter().skip(1).all(|a| !a.daemon),
        "the daemon is not first"
    );
    for (i, a) in set.agents.iter().enumerate() {
        prop_assert!(
            set.agents[..i].iter().all(|b| b.name != a.name),
            "{} twice",
            a.name
        );
        prop_assert!((1..=48).contains(&a.name.len()));
        prop_assert!(a
            .name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_'));
        prop_assert!(!a.command.program.is_empty());
        let p = &a.policy;
        for d in [p.backoff_initial, p.backoff_max, p.min_uptime, p.window] {
            prop_assert!(d <= day && now.checked_add(d).is_some());
        }
        prop_assert!(p.backoff_initial <= p.backoff_max);
        prop_assert!(p.max_restarts <= MAX_RESTARTS);
        // The supervisor doubles the backoff; the cap keeps it within a day.
        prop_assert!(now.checked_add(p.backoff_max.saturating_mul(2)).is_some());
    }
    Ok(())
}

/// A word of a command line without the expansions `from_parts` performs, so printing and parsing must
/// give it back unchanged.
fn plain_word() -> impl Strategy<Value = String> {
    prop_oneof!["[a-z0-9:=./-]{1,8}", "[^$~]{0,8}"]
}

proptest! {
    #[test]
    fn arbitrary_text_never_panics(text in any::<String>()) {
        parse_both(&text)?;
    }

    #[test]
    fn generated_process_sets_are_checked(text in process_set()) {
        parse_both(&text)?;
    }

    #[test]
    fn the_shipped_file_edited_is_checked(text in shipped_mutated()) {
        parse_both(&text)?;
    }

    #[test]
    fn sensible_values_load_as_written(
        stop in 0.0f64..=MAX_SECONDS,
        initial in 0.0f64..100.0,
        extra in 0.0f64..100.0,
        restarts in 0u32..=MAX_RESTARTS,
    ) {
        let text = format!(
            "[supervisor]\nstop_timeout = {}\n[[agent]]\nname = \"blackboardd\"\nbinary = \"blackboardd\"\n\
             backoff_initial = {}\nbackoff_max = {}\nmax_restarts = {restarts}\n",
            toml_float(stop),
            toml_float(initial),
            toml_float(initial + extra),
        );
        let set = config::parse(&text, Path::new("/fuzz/whatisthis.toml"), None);
        prop_assert!(set.is_ok(), "{:?}", set.err());
        if let Ok(set) = set {
            check_set(&set)?;
            prop_assert_eq!(set.settings.stop_timeout, Duration::from_secs_f64(stop));
            let p = &set.agents[0].policy;
            prop_assert_eq!(p.backoff_initial, Duration::from_secs_f64(initial));
            prop_assert_eq!(p.max_restarts, restarts);
            prop_assert!(set.agents[0].daemon);
        }
    }

    #[test]
    fn swap_specs_never_panic_and_print_back(
        line in any::<String>(),
        words in proptest::collection::vec(plain_word(), 1..5),
    ) {
        let _ = CommandSpec::parse(&line);
        if let Ok(spec) = CommandSpec::from_parts(&words[0], &words[1..]) {
            let again = CommandSpec::parse(&spec.to_string());
            prop_assert_eq!(again.as_ref(), Ok(&spec), "printed as {}", spec);
        }
    }
}
