//! `transcribe FILE...`: prints what Whisper hears in each wav file (or any audio or video file, via ffmpeg), through the same `speech::transcriber` code
//! the transcriber agent runs, so a recording can be checked without starting the system.
//!
//! Output: one line per file, `PATH<TAB>TRANSCRIPT` (empty transcript when Whisper heard no speech), or with
//! `--json` one JSON object per line with timings. A file that cannot be read is reported on stderr by name and
//! makes the exit status non-zero; the other files are still transcribed. With `--data DIR` it transcribes a
//! speech set (`DIR/clips.tsv`) and prints each clip's reference, transcript, word errors and time, then the
//! set's word error rate (`speech::wer`); `--defaults` runs whisper.cpp with its own defaults on the same model
//! instead, the reference the project's settings are measured against. This tool must never write anything but
//! its report.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use speech::transcriber::{AudioContext, Transcriber, TranscriberConfig};
use speech::wer::WordErrors;

/// Print the Whisper transcript of each wav file (16 kHz 16-bit PCM mono or stereo) or other audio/video file.
#[derive(Debug, Parser)]
#[command(name = "transcribe", version)]
struct Args {
    /// ggml Whisper model [default: $CACHE/models/ggml-tiny.en-q8_0.bin]
    #[arg(long)]
    model: Option<PathBuf>,
    /// CPU threads for whisper.cpp.
    #[arg(long, default_value_t = 1)]
    threads: u32,
    /// Encoder positions beyond the audio's length (50 = 1 s); `full` runs the whole 30-second window.
    #[arg(long, default_value = "256")]
    audio_ctx_margin: String,
    /// Decoder beam width (1: greedy).
    #[arg(long, default_value_t = 1)]
    beam: u32,
    /// Do not use whisper.cpp's flash attention (on by default).
    #[arg(long)]
    no_flash_attn: bool,
    /// Decode without timestamp tokens (the project decodes with them).
    #[arg(long)]
    no_timestamps: bool,
    /// Re-decode at higher temperatures when the result looks wrong (whisper.cpp's fallback; off by default).
    #[arg(long)]
    fallback: bool,
    /// Do not stop the decoder when its text starts repeating.
    #[arg(long)]
    no_stop_loops: bool,
    /// Cap the decoder at 6 tokens per second of audio + 10.
    #[arg(long)]
    token_cap: bool,
    /// Run whisper.cpp with its own defaults (full window, no flash attention, greedy best of 5, temperature
    /// fallback, timestamps) on the same model: the reference. The settings above are then ignored.
    #[arg(long)]
    defaults: bool,
    /// One JSON object per line: path, text, audio seconds, wall and CPU seconds of the transcription (with
    /// `--data`, also the reference and the word errors, and a last line with the total).
    #[arg(long)]
    json: bool,
    /// A speech set to score: a folder with clips.tsv (columns `file` and `text`, tab-separated, a header row).
    #[arg(long, value_name = "DIR", conflicts_with = "wavs")]
    data: Option<PathBuf>,
    /// Wav files (16 kHz 16-bit PCM, read strictly), or any other audio or video file (its sound decoded by
    /// ffmpeg to 16 kHz mono).
    #[arg(required_unless_present = "data")]
    wavs: Vec<PathBuf>,
}

/// The 16 kHz mono samples of `path`: a `.wav` as it is, anything else through ffmpeg.
fn load(path: &std::path::Path) -> anyhow::Result<Vec<i16>> {
    let is_wav = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("wav"));
    if is_wav {
        Ok(speech::wav::load(path)?)
    } else {
        Ok(speech::media::decode(path)?)
    }
}

fn main() -> ExitCode {
    blackboard::logging::init_at("transcribe", "warn");
    blackboard::agent::exit("transcribe", run(Args::parse()))
}

/// Transcribes every file; `Ok(false)` when some file failed.
fn run(args: Args) -> anyhow::Result<bool> {
    let audio_ctx = match args.audio_ctx_margin.as_str() {
        "full" => AudioContext::Full,
        m => AudioContext::Fitted {
            margin: m.parse().with_context(|| {
                format!("--audio-ctx-margin: `{m}` is neither a number nor `full`")
            })?,
        },
    };
    let model = args
        .model
        .clone()
        .unwrap_or_else(speech::transcriber::default_model_path);
    let config = if args.defaults {
        TranscriberConfig {
            threads: args.threads,
            ..TranscriberConfig::whisper_defaults(model)
        }
    } else {
        TranscriberConfig {
            model,
            threads: args.threads,
            audio_ctx,
            flash_attn: !args.no_flash_attn,
            beam_size: args.beam,
            decoding: speech::transcriber::Decoding {
                whisper_defaults: false,
                timestamps: !args.no_timestamps,
                temperature_fallback: args.fallback,
                stop_loops: !args.no_stop_loops,
                token_cap: args.token_cap,
            },
            ..TranscriberConfig::default()
        }
    };
    let load_started = std::time::Instant::now();
    let mut transcriber = Transcriber::load(config)?;
    let load_s = load_started.elapsed().as_secs_f64();
    if let Some(dir) = &args.data {
        return score(&mut transcriber, dir, args.json);
    }
    let mut all_ok = true;
    let mut stdout = std::io::stdout().lock();
    for path in &args.wavs {
        let cpu_before = cpu_seconds();
        let result = load(path).and_then(|samples| {
            transcriber
                .transcribe(&samples)
                .with_context(|| path.display().to_string())
                .map(|t| (samples.len(), t))
        });
        match result {
            Ok((n, transcript)) => {
                let cpu_s = cpu_seconds() - cpu_before;
                let text = transcript.as_ref().map(|t| t.text.as_str()).unwrap_or("");
                if args.json {
                    let line = serde_json::json!({
                        "path": path.display().to_string(),
                        "text": text,
                        "audio_s": n as f64 / f64::from(speech::wav::SAMPLE_RATE),
                        "transcribe_s": transcript.as_ref().map(|t| t.elapsed.as_secs_f64()),
                        "audio_ctx": transcript.as_ref().map(|t| t.audio_ctx),
                        "cpu_s": cpu_s,
                        "model_load_s": load_s,
                    });
                    writeln!(stdout, "{line}")?;
                } else {
                    writeln!(stdout, "{}\t{text}", path.display())?;
                }
            }
            Err(e) => {
                all_ok = false;
                eprintln!("transcribe: {e:#}");
            }
        }
    }
    Ok(all_ok)
}

/// Transcribes the speech set in `dir` and prints each clip's word errors and the total; `Ok(false)` when some
/// clip could not be transcribed (it is left out of the total).
fn score(transcriber: &mut Transcriber, dir: &std::path::Path, json: bool) -> anyhow::Result<bool> {
    let clips = speech::wer::read_clips(dir)?;
    let mut stdout = std::io::stdout().lock();
    let mut total = WordErrors::default();
    let mut times_ms = Vec::new();
    let mut all_ok = true;
    for clip in &clips {
        let result = load(&clip.path).and_then(|samples| {
            let started = std::time::Instant::now();
            let transcript = transcriber
                .transcribe(&samples)
                .with_context(|| clip.path.display().to_string())?;
            Ok((transcript, started.elapsed()))
        });
        let (transcript, elapsed) = match result {
            Ok(r) => r,
            Err(e) => {
                all_ok = false;
                eprintln!("transcribe: {e:#}");
                continue;
            }
        };
        let text = transcript.as_ref().map_or("", |t| t.text.as_str());
        let errors = WordErrors::of(&clip.text, text);
        total += errors;
        let ms = elapsed.as_secs_f64() * 1e3;
        times_ms.push(ms);
        let file = clip
            .path
            .file_name()
            .map_or_else(String::new, |f| f.to_string_lossy().into_owned());
        if json {
            let line = serde_json::json!({
                "file": file,
                "reference": clip.text,
                "text": text,
                "errors": errors.errors,
                "words": errors.words,
                "transcribe_ms": ms,
                "audio_ctx": transcript.as_ref().map(|t| t.audio_ctx),
            });
            writeln!(stdout, "{line}")?;
        } else {
            writeln!(stdout, "{file}\t{errors}\t{ms:.0} ms")?;
            writeln!(stdout, "  said:  {}", clip.text)?;
            writeln!(stdout, "  heard: {text}")?;
        }
    }
    times_ms.sort_by(f64::total_cmp);
    let median = times_ms.get(times_ms.len() / 2).copied().unwrap_or(0.0);
    let sum: f64 = times_ms.iter().sum();
    if json {
        let line = serde_json::json!({
            "total": {"clips": times_ms.len(), "errors": total.errors, "words": total.words,
                      "wer": total.rate(), "median_ms": median, "sum_ms": sum},
        });
        writeln!(stdout, "{line}")?;
    } else {
        writeln!(
            stdout,
            "total\t{total}\t{} clips, median {median:.0} ms, sum {sum:.0} ms",
            times_ms.len()
        )?;
    }
    Ok(all_ok)
}

/// CPU time used by this process so far (all threads), in seconds. Wall time on a shared machine depends on
/// the other load; CPU time shows what the transcription itself costs.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes into the struct it is given.
    let usage = unsafe {
        let mut usage: libc::rusage = std::mem::zeroed();
        if libc::getrusage(libc::RUSAGE_SELF, &mut usage) != 0 {
            return 0.0;
        }
        usage
    };
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    secs(usage.ru_utime) + secs(usage.ru_stime)
}
