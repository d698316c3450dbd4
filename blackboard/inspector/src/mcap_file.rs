//! A recording of the blackboard as an MCAP file (<https://mcap.dev>): what `bb record` writes and `bb play` and
//! `bb info` read. One channel per key (its topic is the key's name), one message per accepted write, in the
//! order the recorder saw them. Each message carries the write's blackboard header — sequence, time, validity,
//! priority, writer — beside its value, so a replay writes exactly what was accepted, as it was.
//!
//! Camera frames are `foxglove.RawImage` (protobuf), so Foxglove or any MCAP tool shows the camera as video;
//! everything else (small values, features, audio, invalidations) is JSON under the schema
//! `whatisthis.Entry`. A message's log time is the daemon's stamp on the write moved to the Unix epoch; the
//! monotonic stamp itself is kept in the header, since that is the clock every process of a boot shares.

use std::borrow::Cow;
use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Seek, Write};
use std::path::Path;

use anyhow::{bail, Context};
use serde::{Deserialize, Serialize};
use shared::payload::{Audio, Features, Frame};
use shared::value::{SmallValue, Value, ValueKind};

use crate::entry::{Content, FrameMeta, Payload, Record, Stamp};
use crate::protobuf::{self, Encoder, Field, FieldSpec, FileSpec, Type};

/// The MCAP profile of a recording.
pub const PROFILE: &str = "whatisthis";
/// Name of the metadata record that describes the recording session.
pub const METADATA: &str = "whatisthis.recording";
/// Schema of the JSON messages.
const ENTRY_SCHEMA: &str = "whatisthis.Entry";
/// Schema of frames.
const IMAGE_SCHEMA: &str = "foxglove.RawImage";
/// The `RawImage` field that carries the blackboard header (as the JSON of [`Header`]); Foxglove's panels read
/// the image fields and leave it alone.
const ENTRY_FIELD: u32 = 100;

/// What a message says besides a frame's pixels: the JSON of every message, and of a frame's entry field.
#[derive(Serialize, Deserialize)]
struct Header<'a> {
    entry: Cow<'a, Stamp>,
    #[serde(flatten)]
    body: Body<'a>,
}

/// A write's value as JSON, tagged with its kind; borrowed from the [`Content`] when written, owned when read.
#[derive(Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
enum Body<'a> {
    None,
    Bool {
        value: bool,
    },
    Int {
        value: i64,
    },
    Float {
        value: f64,
    },
    Text {
        value: Cow<'a, str>,
    },
    /// The face as people read it, and its two bytes, which say it exactly.
    Face {
        value: String,
        raw: Vec<u8>,
    },
    /// A frame's header; its pixels are the RawImage's.
    Frame(Cow<'a, FrameMeta>),
    Features(Cow<'a, Payload<Features>>),
    Audio(Cow<'a, Payload<Audio>>),
}

fn body_of(content: &Content) -> anyhow::Result<Body<'_>> {
    Ok(match content {
        Content::Nothing => Body::None,
        Content::Small(Value::Bool(value)) => Body::Bool { value: *value },
        Content::Small(Value::Int(value)) => Body::Int { value: *value },
        Content::Small(Value::Float(value)) => Body::Float { value: *value },
        Content::Small(Value::Text(value)) => Body::Text {
            value: Cow::Borrowed(value),
        },
        Content::Small(v @ Value::Face(_)) => Body::Face {
            value: v.to_string(),
            raw: v.encode()?.as_bytes().to_vec(),
        },
        Content::Frame(p) => Body::Frame(Cow::Borrowed(&p.meta)),
        Content::Features(p) => Body::Features(Cow::Borrowed(p)),
        Content::Audio(p) => Body::Audio(Cow::Borrowed(p)),
    })
}

/// The content a message's body describes; `pixels` are a frame's.
fn content_of(body: Body<'_>, pixels: Option<Vec<u8>>) -> anyhow::Result<Content> {
    Ok(match body {
        Body::None => Content::Nothing,
        Body::Bool { value } => Content::Small(Value::Bool(value)),
        Body::Int { value } => Content::Small(Value::Int(value)),
        Body::Float { value } => Content::Small(Value::Float(value)),
        Body::Text { value } => Content::Small(Value::Text(value.into_owned())),
        Body::Face { value, raw } => {
            let bytes = SmallValue::from_raw(&raw)?;
            Content::Small(
                Value::decode(ValueKind::Face, &bytes)
                    .with_context(|| format!("face {value:?}: its bytes {raw:?} are not a face"))?,
            )
        }
        Body::Frame(meta) => {
            let Some(data) = pixels else {
                bail!("a frame outside a {IMAGE_SCHEMA} message");
            };
            let frame = Payload::<Frame> {
                meta: meta.into_owned(),
                data,
            };
            frame.check().map_err(anyhow::Error::msg)?;
            Content::Frame(frame)
        }
        Body::Features(p) => Content::Features(p.into_owned()),
        Body::Audio(p) => Content::Audio(p.into_owned()),
    })
}

const TIMESTAMP: FileSpec = FileSpec {
    name: "google/protobuf/timestamp.proto",
    package: "google.protobuf",
    dependencies: &[],
    message: "Timestamp",
    fields: &[
        FieldSpec {
            name: "seconds",
            number: 1,
            kind: Type::INT64,
            type_name: None,
        },
        FieldSpec {
            name: "nanos",
            number: 2,
            kind: Type::INT32,
            type_name: None,
        },
    ],
};

/// Foxglove's `RawImage` (foxglove/schemas, RawImage.proto) and the entry field.
const RAW_IMAGE: FileSpec = FileSpec {
    name: "foxglove/RawImage.proto",
    package: "foxglove",
    dependencies: &["google/protobuf/timestamp.proto"],
    message: "RawImage",
    fields: &[
        FieldSpec {
            name: "timestamp",
            number: 1,
            kind: Type::MESSAGE,
            type_name: Some(".google.protobuf.Timestamp"),
        },
        FieldSpec {
            name: "frame_id",
            number: 7,
            kind: Type::STRING,
            type_name: None,
        },
        FieldSpec {
            name: "width",
            number: 2,
            kind: Type::FIXED32,
            type_name: None,
        },
        FieldSpec {
            name: "height",
            number: 3,
            kind: Type::FIXED32,
            type_name: None,
        },
        FieldSpec {
            name: "encoding",
            number: 4,
            kind: Type::STRING,
            type_name: None,
        },
        FieldSpec {
            name: "step",
            number: 5,
            kind: Type::FIXED32,
            type_name: None,
        },
        FieldSpec {
            name: "data",
            number: 6,
            kind: Type::BYTES,
            type_name: None,
        },
        FieldSpec {
            name: "whatisthis_entry",
            number: ENTRY_FIELD,
            kind: Type::STRING,
            type_name: None,
        },
    ],
};

/// The JSON Schema of the JSON messages (what a panel can plot, and what an MCAP tool shows).
fn entry_json_schema() -> String {
    serde_json::json!({
        "title": ENTRY_SCHEMA,
        "description": "One accepted write of a whatisthis blackboard key: its header and its value",
        "type": "object",
        "properties": {
            "entry": {
                "type": "object",
                "properties": {
                    "seq": {"type": "integer"},
                    "written_ns": {"type": "integer", "description": "CLOCK_MONOTONIC ns"},
                    "validity_ns": {"type": "integer", "description": "0: no expiry"},
                    "priority": {"type": "number"},
                    "writer": {"type": "string"},
                    "writer_pid": {"type": "integer"}
                }
            },
            "kind": {"type": "string", "enum": ["none", "bool", "int", "float", "text", "face", "features", "audio"]},
            "value": {},
            "data": {"type": "array", "items": {"type": "number"}, "description": "features' values, audio's samples"}
        }
    })
    .to_string()
}

/// How a recording's chunks are compressed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Compression {
    /// Stored as they are.
    None,
    /// LZ4: fast, modest.
    Lz4,
    /// Zstandard at its default level (3): the default, chosen by `scripts/bench record` on real photos.
    Zstd,
}

/// Writes a recording.
pub struct RecordingWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    /// Channel of (key, holds frames).
    channels: HashMap<(String, bool), u16>,
    image_schema: Option<u16>,
    entry_schema: Option<u16>,
    /// Unix ns minus monotonic ns when the recording began.
    epoch_offset_ns: i128,
}

impl<W: Write + Seek> RecordingWriter<W> {
    /// A recording into `out`, compressed as `compression`, describing `session` in its metadata.
    pub fn new(
        out: W,
        compression: Compression,
        session: std::collections::BTreeMap<String, String>,
    ) -> anyhow::Result<Self> {
        let compression = match compression {
            Compression::None => None,
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::Zstd => Some(mcap::Compression::Zstd),
        };
        let mut mcap = mcap::WriteOptions::new()
            .profile(PROFILE)
            .compression(compression)
            // No compression threads: the recorder is one more reader on a 2-core robot, not a batch job.
            .compression_threads(0)
            .create(out)?;
        mcap.write_metadata(&mcap::records::Metadata {
            name: METADATA.into(),
            metadata: session,
        })?;
        Ok(Self {
            mcap,
            channels: HashMap::new(),
            image_schema: None,
            entry_schema: None,
            epoch_offset_ns: epoch_offset_ns(),
        })
    }

    fn channel(&mut self, key: &str, frames: bool) -> anyhow::Result<u16> {
        if let Some(&id) = self.channels.get(&(key.to_owned(), frames)) {
            return Ok(id);
        }
        let (schema, encoding) = if frames {
            let id = match self.image_schema {
                Some(id) => id,
                None => {
                    let data = protobuf::descriptor_set(&[&TIMESTAMP, &RAW_IMAGE]);
                    let id = self.mcap.add_schema(IMAGE_SCHEMA, "protobuf", &data)?;
                    *self.image_schema.insert(id)
                }
            };
            (id, "protobuf")
        } else {
            let id = match self.entry_schema {
                Some(id) => id,
                None => {
                    let data = entry_json_schema();
                    let id = self
                        .mcap
                        .add_schema(ENTRY_SCHEMA, "jsonschema", data.as_bytes())?;
                    *self.entry_schema.insert(id)
                }
            };
            (id, "json")
        };
        let id = self
            .mcap
            .add_channel(schema, key, encoding, &Default::default())?;
        self.channels.insert((key.to_owned(), frames), id);
        Ok(id)
    }

    /// Appends one accepted write; returns the bytes of its message.
    pub fn write(&mut self, record: &Record) -> anyhow::Result<usize> {
        let frames = matches!(record.content, Content::Frame(_));
        let channel_id = self.channel(&record.key, frames)?;
        let header = Header {
            entry: Cow::Borrowed(&record.stamp),
            body: body_of(&record.content)?,
        };
        let json = serde_json::to_string(&header)?;
        let unix_ns = i128::from(record.stamp.written_ns) + self.epoch_offset_ns;
        let log_time = u64::try_from(unix_ns.max(0)).unwrap_or(u64::MAX);
        let data = match &record.content {
            Content::Frame(frame) => {
                let mut ts = Encoder::default();
                ts.uint(1, log_time / 1_000_000_000)
                    .uint(2, log_time % 1_000_000_000);
                let (width, pixels) = (frame.meta.width, &frame.data);
                let mut m = Encoder::with_capacity(pixels.len() + json.len() + 64);
                m.message(1, &ts)
                    .string(7, &record.key)
                    .fixed32(2, width)
                    .fixed32(3, frame.meta.height)
                    .string(4, "rgb8")
                    .fixed32(5, width.saturating_mul(3))
                    .bytes(6, pixels)
                    .string(ENTRY_FIELD, &json);
                m.finish()
            }
            _ => json.into_bytes(),
        };
        self.mcap.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                // MCAP's sequence is 32 bits; the full one is in the header.
                sequence: record.stamp.seq as u32,
                log_time,
                publish_time: log_time,
            },
            &data,
        )?;
        Ok(data.len())
    }

    /// Ends the current chunk and hands everything to the file, so a recorder killed later loses nothing before
    /// this point.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.mcap.flush()?;
        Ok(())
    }

    /// Writes the summary and the footer: the file is complete.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.mcap.finish()?;
        Ok(())
    }
}

/// Unix time minus monotonic time, now.
fn epoch_offset_ns() -> i128 {
    let unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i128);
    unix - i128::from(shared::clock::now_ns())
}

/// One message as read back: its write, and its log time (Unix ns).
#[derive(Debug)]
pub struct Read {
    /// The write.
    pub record: Record,
    /// The message's log time.
    pub log_time: u64,
}

/// Reads a recording's messages in file order.
pub struct RecordingReader {
    messages: mcap::io::MessageReader<BufReader<File>>,
    path: String,
    read: u64,
}

/// How a read of a recording ended early.
#[derive(Debug)]
pub enum Cut {
    /// The file ends inside a record: its recorder was stopped before it finished the file (killed, or the disk
    /// filled). Everything before is good.
    Truncated,
}

impl RecordingReader {
    /// Opens `path`.
    pub fn open(path: &Path) -> anyhow::Result<Self> {
        let file = File::open(path).with_context(|| format!("open {}", path.display()))?;
        Ok(Self {
            messages: mcap::io::MessageReader::new(BufReader::with_capacity(1 << 20, file)),
            path: path.display().to_string(),
            read: 0,
        })
    }

    /// The next message: `Ok(None)` at the end of a complete file, `Err(Cut)` at the end of a truncated one, and
    /// an error for anything that is not a recording.
    pub fn next_read(&mut self) -> anyhow::Result<Result<Option<Read>, Cut>> {
        let message = match self.messages.next() {
            None => return Ok(Ok(None)),
            Some(Ok(m)) => m,
            // A file cut inside a chunk reads as a chunk that ends early.
            Some(Err(mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc))
                if self.read > 0 =>
            {
                return Ok(Err(Cut::Truncated))
            }
            Some(Err(mcap::McapError::BadMagic)) => {
                bail!(
                    "{} is not an MCAP file (it does not start with MCAP's magic bytes)",
                    self.path
                )
            }
            Some(Err(mcap::McapError::UnexpectedEof)) => {
                bail!(
                    "{} ends before its first message: it is empty or cut short",
                    self.path
                )
            }
            Some(Err(e)) => bail!("{} is damaged after message {}: {e}", self.path, self.read),
        };
        self.read += 1;
        let record = decode(&message).with_context(|| {
            format!(
                "{}: message {} (channel {:?}, schema {:?})",
                self.path,
                self.read,
                message.channel.topic,
                message.channel.schema.as_ref().map(|s| s.name.as_str())
            )
        })?;
        Ok(Ok(Some(Read {
            record,
            log_time: message.log_time,
        })))
    }
}

/// The write a message holds.
fn decode(message: &mcap::Message<'_>) -> anyhow::Result<Record> {
    let channel = &message.channel;
    let schema = channel.schema.as_ref().map(|s| s.name.as_str());
    let key = channel.topic.clone();
    shared::KeyName::new(&key).with_context(|| format!("topic {key:?} is not a blackboard key"))?;
    let (header, image) = match (schema, channel.message_encoding.as_str()) {
        (Some(ENTRY_SCHEMA), "json") => {
            let header: Header = serde_json::from_slice(&message.data)
                .context("the message is not a whatisthis entry")?;
            (header, None)
        }
        (Some(IMAGE_SCHEMA), "protobuf") => decode_image(&message.data)?,
        (schema, encoding) => bail!(
            "not a whatisthis recording's channel: schema {schema:?} in encoding {encoding:?} (a recording has \
             {ENTRY_SCHEMA} in json and {IMAGE_SCHEMA} in protobuf)"
        ),
    };
    Ok(Record {
        key,
        stamp: header.entry.into_owned(),
        content: content_of(header.body, image)?,
    })
}

fn decode_image(data: &[u8]) -> anyhow::Result<(Header<'static>, Option<Vec<u8>>)> {
    let (mut size, mut pixels, mut entry) = ((0, 0), None, None);
    for (number, field) in protobuf::fields(data)? {
        match (number, field) {
            (2, Field::Fixed32(w)) => size.0 = w,
            (3, Field::Fixed32(h)) => size.1 = h,
            (4, Field::Bytes(e)) if e != b"rgb8" => {
                bail!(
                    "image encoding {:?}: a recording holds rgb8",
                    String::from_utf8_lossy(e)
                )
            }
            (6, Field::Bytes(b)) => pixels = Some(b.to_vec()),
            (ENTRY_FIELD, Field::Bytes(b)) => entry = Some(b),
            _ => {}
        }
    }
    let entry =
        entry.context("a RawImage without the whatisthis_entry field: not a recording's")?;
    let header: Header =
        serde_json::from_slice(entry).context("its whatisthis_entry is not a whatisthis entry")?;
    if let Body::Frame(meta) = &header.body {
        if (meta.width, meta.height) != size {
            bail!(
                "the RawImage is {}×{} but its entry says {}×{}",
                size.0,
                size.1,
                meta.width,
                meta.height
            );
        }
    }
    Ok((header, pixels))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::entry::{AudioMeta, FeatureMeta};

    fn stamp(seq: u64) -> Stamp {
        Stamp {
            seq,
            written_ns: 1_000 + seq,
            validity_ns: 100_000_000,
            priority: 1.5,
            writer: "camera".into(),
            writer_pid: 42,
        }
    }

    fn every_kind() -> Vec<Record> {
        let contents = vec![
            Content::Small(Value::Bool(true)),
            Content::Small(Value::Int(-7)),
            Content::Small(Value::Float(0.1 + 0.2)),
            Content::Small(Value::Text("what is this?".into())),
            Content::Small(
                Value::parse_cli("mouth=open,expression=happy", Some(ValueKind::Face)).unwrap(),
            ),
            Content::Nothing,
            Content::Frame(Payload {
                meta: FrameMeta {
                    width: 4,
                    height: 2,
                    frame_seq: 9,
                    captured_ns: 77,
                },
                data: (0..24).collect(),
            }),
            Content::Features(Payload {
                meta: FeatureMeta {
                    frame_seq: 9,
                    frame_captured_ns: 77,
                    model: "dinov2-s14".into(),
                },
                data: vec![0.1, -3.25e-7, f32::MAX],
            }),
            Content::Audio(Payload {
                meta: AudioMeta {
                    sample_rate: 16_000,
                    candidate: 3,
                    start_ns: 5,
                    end_ns: 6,
                },
                data: vec![i16::MIN, 0, i16::MAX],
            }),
        ];
        contents
            .into_iter()
            .enumerate()
            .map(|(i, content)| Record {
                key: format!("k{i}"),
                stamp: stamp(i as u64 + 1),
                content,
            })
            .collect()
    }

    fn write_all(path: &Path, records: &[Record], compression: Compression) {
        let file = std::io::BufWriter::new(File::create(path).unwrap());
        let mut w = RecordingWriter::new(file, compression, Default::default()).unwrap();
        for r in records {
            w.write(r).unwrap();
        }
        w.finish().unwrap();
    }

    fn read_all(path: &Path) -> (Vec<Record>, bool) {
        let mut r = RecordingReader::open(path).unwrap();
        let mut out = Vec::new();
        loop {
            match r.next_read().unwrap() {
                Ok(Some(m)) => out.push(m.record),
                Ok(None) => return (out, true),
                Err(Cut::Truncated) => return (out, false),
            }
        }
    }

    #[test]
    fn every_kind_reads_back_as_written() {
        let dir = tempfile::tempdir().unwrap();
        for c in [Compression::None, Compression::Lz4, Compression::Zstd] {
            let path = dir.path().join("r.mcap");
            let records = every_kind();
            write_all(&path, &records, c);
            assert_eq!(read_all(&path), (records, true), "{c:?}");
        }
    }

    #[test]
    fn a_cut_file_gives_what_came_before_the_cut() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let file = std::io::BufWriter::new(File::create(&path).unwrap());
        let mut w = RecordingWriter::new(file, Compression::None, Default::default()).unwrap();
        let records = every_kind();
        for r in &records[..4] {
            w.write(r).unwrap();
        }
        w.flush().unwrap();
        for r in &records[4..] {
            w.write(r).unwrap();
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() * 3 / 4]).unwrap();
        let (read, complete) = read_all(&cut);
        assert!(!complete);
        assert_eq!(read[..], records[..read.len()]);
        assert!(read.len() >= 4, "only {} read", read.len());
    }

    #[test]
    fn a_foreign_file_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.mcap");
        std::fs::write(&path, b"PNG and nothing like MCAP").unwrap();
        let e = RecordingReader::open(&path)
            .unwrap()
            .next_read()
            .unwrap_err();
        assert!(e.to_string().contains("not an MCAP file"), "{e}");
    }
}
