//! The few pieces of Protocol Buffers a recording needs: camera frames are stored as `foxglove.RawImage`
//! messages, which Foxglove decodes with the schema the file carries (a serialised `FileDescriptorSet`). The
//! wire format is small enough to write here (varints, fixed32, length-delimited fields) rather than pull in a
//! code generator for one message.

/// Wire type of a varint field.
const VARINT: u32 = 0;
/// Wire type of a 64-bit field.
const FIXED64: u32 = 1;
/// Wire type of a length-delimited field (strings, bytes, messages).
const LEN: u32 = 2;
/// Wire type of a 32-bit field.
const FIXED32: u32 = 5;

/// Appends protobuf fields to a buffer.
#[derive(Default)]
pub struct Encoder {
    buf: Vec<u8>,
}

impl Encoder {
    /// An encoder whose buffer starts with room for `capacity` bytes.
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            buf: Vec::with_capacity(capacity),
        }
    }

    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.buf.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.buf.push(v as u8);
    }

    fn tag(&mut self, field: u32, wire: u32) {
        self.varint(u64::from(field << 3 | wire));
    }

    /// A varint field (int32, int64, uint32, uint64, enums, bools).
    pub fn uint(&mut self, field: u32, v: u64) -> &mut Self {
        self.tag(field, VARINT);
        self.varint(v);
        self
    }

    /// A fixed32 field.
    pub fn fixed32(&mut self, field: u32, v: u32) -> &mut Self {
        self.tag(field, FIXED32);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A bytes field.
    pub fn bytes(&mut self, field: u32, v: &[u8]) -> &mut Self {
        self.tag(field, LEN);
        self.varint(v.len() as u64);
        self.buf.extend_from_slice(v);
        self
    }

    /// A string field.
    pub fn string(&mut self, field: u32, v: &str) -> &mut Self {
        self.bytes(field, v.as_bytes())
    }

    /// An embedded message field.
    pub fn message(&mut self, field: u32, m: &Encoder) -> &mut Self {
        self.bytes(field, &m.buf)
    }

    /// The encoded message.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// One field of a decoded message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Field<'a> {
    /// A varint.
    Uint(u64),
    /// A fixed32.
    Fixed32(u32),
    /// A fixed64.
    Fixed64(u64),
    /// Length-delimited bytes.
    Bytes(&'a [u8]),
}

/// Why bytes are not a protobuf message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The message ends inside a field.
    #[error("protobuf message cut short at byte {0}")]
    Truncated(usize),
    /// A wire type this format does not have (groups are not used by any schema here).
    #[error(
        "protobuf wire type {wire} at byte {at} is not one of varint, fixed32, fixed64, bytes"
    )]
    WireType {
        /// The wire type found.
        wire: u32,
        /// Where.
        at: usize,
    },
    /// A varint longer than 64 bits.
    #[error("protobuf varint at byte {0} is longer than 64 bits")]
    Varint(usize),
}

/// The fields of a message, in order: `(number, value)`.
pub fn fields(mut b: &[u8]) -> Result<Vec<(u32, Field<'_>)>, DecodeError> {
    let total = b.len();
    let mut out = Vec::new();
    while !b.is_empty() {
        let at = total - b.len();
        let key = read_varint(&mut b, at)?;
        let field = (key >> 3) as u32;
        let wire = (key & 7) as u32;
        let at = total - b.len();
        let value = match wire {
            VARINT => Field::Uint(read_varint(&mut b, at)?),
            FIXED32 => Field::Fixed32(u32::from_le_bytes(
                take(&mut b, 4, at)?
                    .try_into()
                    .map_err(|_| DecodeError::Truncated(at))?,
            )),
            FIXED64 => Field::Fixed64(u64::from_le_bytes(
                take(&mut b, 8, at)?
                    .try_into()
                    .map_err(|_| DecodeError::Truncated(at))?,
            )),
            LEN => {
                let len = read_varint(&mut b, at)?;
                let len = usize::try_from(len).map_err(|_| DecodeError::Truncated(at))?;
                Field::Bytes(take(&mut b, len, at)?)
            }
            wire => return Err(DecodeError::WireType { wire, at }),
        };
        out.push((field, value));
    }
    Ok(out)
}

fn take<'a>(b: &mut &'a [u8], n: usize, at: usize) -> Result<&'a [u8], DecodeError> {
    if b.len() < n {
        return Err(DecodeError::Truncated(at));
    }
    let (head, rest) = b.split_at(n);
    *b = rest;
    Ok(head)
}

fn read_varint(b: &mut &[u8], at: usize) -> Result<u64, DecodeError> {
    let mut v = 0u64;
    for i in 0..10 {
        let Some((&byte, rest)) = b.split_first() else {
            return Err(DecodeError::Truncated(at));
        };
        *b = rest;
        v |= u64::from(byte & 0x7f) << (7 * i);
        if byte & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err(DecodeError::Varint(at))
}

/// A field type, by its number in `FieldDescriptorProto.Type`; the ones the schemas here use.
#[derive(Clone, Copy)]
pub struct Type(u64);

impl Type {
    pub const INT64: Self = Self(3);
    pub const INT32: Self = Self(5);
    pub const FIXED32: Self = Self(7);
    pub const STRING: Self = Self(9);
    pub const MESSAGE: Self = Self(11);
    pub const BYTES: Self = Self(12);
}

/// One field of a message schema: name, number, type and, for a message field, its type's full name.
pub struct FieldSpec {
    /// Field name.
    pub name: &'static str,
    /// Field number.
    pub number: u32,
    /// Field type.
    pub kind: Type,
    /// For `Type::MESSAGE`: the type's full name with a leading dot (`.google.protobuf.Timestamp`).
    pub type_name: Option<&'static str>,
}

/// One `.proto` file with one message, as a `FileDescriptorProto`.
pub struct FileSpec {
    /// File name (`foxglove/RawImage.proto`).
    pub name: &'static str,
    /// Package (`foxglove`).
    pub package: &'static str,
    /// Files it imports.
    pub dependencies: &'static [&'static str],
    /// The message's name.
    pub message: &'static str,
    /// Its fields.
    pub fields: &'static [FieldSpec],
}

/// A serialised `google.protobuf.FileDescriptorSet` of `files` (dependencies first), the schema data MCAP's
/// `protobuf` encoding asks for.
pub fn descriptor_set(files: &[&FileSpec]) -> Vec<u8> {
    // FileDescriptorSet.file = 1; FileDescriptorProto: name 1, package 2, dependency 3, message_type 4,
    // syntax 12; DescriptorProto: name 1, field 2; FieldDescriptorProto: name 1, number 3, label 4, type 5,
    // type_name 6, json_name 10.
    const LABEL_OPTIONAL: u64 = 1;
    let mut set = Encoder::default();
    for f in files {
        let mut message = Encoder::default();
        message.string(1, f.message);
        for field in f.fields {
            let mut fd = Encoder::default();
            fd.string(1, field.name)
                .uint(3, u64::from(field.number))
                .uint(4, LABEL_OPTIONAL)
                .uint(5, field.kind.0);
            if let Some(t) = field.type_name {
                fd.string(6, t);
            }
            fd.string(10, &json_name(field.name));
            message.message(2, &fd);
        }
        let mut file = Encoder::default();
        file.string(1, f.name).string(2, f.package);
        for d in f.dependencies {
            file.string(3, d);
        }
        file.message(4, &message).string(12, "proto3");
        set.message(1, &file);
    }
    set.finish()
}

/// protoc's JSON name of a field: `frame_id` → `frameId`.
fn json_name(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    let mut upper = false;
    for c in name.chars() {
        if c == '_' {
            upper = true;
        } else if upper {
            out.extend(c.to_uppercase());
            upper = false;
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_read_back_what_was_written() {
        let mut inner = Encoder::default();
        inner.uint(1, 300);
        let mut e = Encoder::default();
        e.message(1, &inner)
            .fixed32(2, 640)
            .string(4, "rgb8")
            .bytes(6, &[1, 2, 3])
            .uint(9, u64::MAX);
        let bytes = e.finish();
        let f = fields(&bytes).unwrap();
        assert_eq!(f[0].0, 1);
        assert_eq!(
            fields(match f[0].1 {
                Field::Bytes(b) => b,
                _ => panic!("not bytes"),
            })
            .unwrap(),
            vec![(1, Field::Uint(300))]
        );
        assert_eq!(f[1], (2, Field::Fixed32(640)));
        assert_eq!(f[2], (4, Field::Bytes(b"rgb8")));
        assert_eq!(f[3], (6, Field::Bytes(&[1, 2, 3])));
        assert_eq!(f[4], (9, Field::Uint(u64::MAX)));
    }

    #[test]
    fn cut_or_foreign_bytes_are_errors_not_panics() {
        let mut e = Encoder::default();
        e.bytes(6, &[7; 100]);
        let bytes = e.finish();
        for cut in 0..bytes.len() - 1 {
            let r = fields(&bytes[..cut]);
            assert!(cut == 0 || r.is_err(), "cut at {cut} read as {r:?}");
        }
        assert!(matches!(fields(&[0x0b]), Err(DecodeError::WireType { .. })));
        assert!(matches!(
            fields(&[0x08, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01]),
            Err(DecodeError::Varint(_))
        ));
    }

    #[test]
    fn json_names_are_protocs() {
        assert_eq!(json_name("frame_id"), "frameId");
        assert_eq!(json_name("width"), "width");
    }
}
