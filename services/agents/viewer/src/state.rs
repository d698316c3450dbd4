//! What the page shows, computed from the blackboard's entries at one instant: the name (only while its entry is
//! valid), the face, the dialogue, whether a camera is writing, and a row per entry for the table.

use serde::Serialize;
use shared::{keys, EntrySlot, Face, Mouth, Value, ValueKind};

/// Longest value text shown in the table.
const VALUE_CHARS: usize = 60;

/// The face as the page draws it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct FaceView {
    /// `neutral`, `open` or `closed`.
    pub mouth: &'static str,
    /// `neutral`, `happy` or `puzzled`.
    pub expression: &'static str,
}

impl From<Face> for FaceView {
    fn from(f: Face) -> Self {
        Self {
            mouth: match f.mouth {
                Mouth::Neutral => "neutral",
                Mouth::Open => "open",
                Mouth::Closed => "closed",
            },
            expression: match f.expression {
                1 => "happy",
                2 => "puzzled",
                _ => "neutral",
            },
        }
    }
}

/// The last exchange.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct DialogueView {
    /// What the robot heard.
    pub heard: String,
    /// What it replied.
    pub replied: String,
}

impl DialogueView {
    /// Splits the `dialogue` entry, "heard<TAB>replied"; text without a tab is all heard.
    pub fn parse(text: &str) -> Self {
        let (heard, replied) = text.split_once('\t').unwrap_or((text, ""));
        Self {
            heard: heard.to_owned(),
            replied: replied.to_owned(),
        }
    }
}

/// The camera, while its entry is valid.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CameraView {
    /// Who writes it.
    pub writer: String,
    /// Its write rate, Hz (the daemon's smoothed count).
    pub rate_hz: f64,
}

/// One row of the entries table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EntryRow {
    /// The key.
    pub key: String,
    /// Kind of value (`text`, `frame`, …; `none` when invalidated).
    pub kind: &'static str,
    /// Whether the value is valid now.
    pub valid: bool,
    /// Seconds since the last accepted write.
    pub age_s: Option<f64>,
    /// Seconds of validity left; `None` for no expiry.
    pub validity_left_s: Option<f64>,
    /// Who writes it and how often (in the page's JSON, fields of the row itself).
    #[serde(flatten)]
    pub writes: WritesView,
    /// The value, shortened; payloads by size.
    pub value: String,
}

/// Who writes an entry and how often, as its row in the entries table shows it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WritesView {
    /// Priority of the last accepted write.
    pub priority: f64,
    /// Agent that wrote it last.
    pub writer: String,
    /// Its process id.
    pub writer_pid: u32,
    /// Accepted writes per second.
    pub rate_hz: f64,
    /// Accepted writes so far.
    pub seq: u64,
}

/// The blackboard the page shows.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BoardView {
    /// Whether the viewer is connected to it (false while it waits for the daemon).
    pub connected: bool,
    /// Its domain.
    pub domain: String,
}

/// Everything the page shows at one instant.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PageState {
    /// The blackboard watched (in the page's JSON, fields of the state itself).
    #[serde(flatten)]
    pub board: BoardView,
    /// Whether the robot is speaking.
    pub speaking: bool,
    /// The name to draw over the picture, while its entry is valid.
    pub name: Option<String>,
    /// The face, while the lips agent keeps it valid.
    pub face: Option<FaceView>,
    /// The last exchange.
    pub dialogue: Option<DialogueView>,
    /// The camera, while it writes.
    pub camera: Option<CameraView>,
    /// Every entry, by key.
    pub entries: Vec<EntryRow>,
}

impl PageState {
    /// The state before the blackboard is reached.
    pub fn waiting(domain: &str) -> Self {
        Self {
            board: BoardView {
                connected: false,
                domain: domain.to_owned(),
            },
            speaking: false,
            name: None,
            face: None,
            dialogue: None,
            camera: None,
            entries: Vec::new(),
        }
    }

    /// The state that `entries` show at `now_ns`.
    pub fn from_entries(domain: &str, entries: &[EntrySlot], now_ns: u64) -> Self {
        let find = |key: &str| entries.iter().find(|s| s.key.as_str() == key);
        let value = |key: &str| find(key).and_then(|s| s.small_value(now_ns));
        let name = match value(keys::NAME) {
            Some(Value::Text(t)) if !t.is_empty() => Some(t),
            _ => None,
        };
        let face = match value(keys::FACE) {
            Some(Value::Face(f)) => Some(f.into()),
            _ => None,
        };
        let dialogue = match value(keys::DIALOGUE) {
            Some(Value::Text(t)) if !t.is_empty() => Some(DialogueView::parse(&t)),
            _ => None,
        };
        let camera = find(keys::CAMERA)
            .filter(|s| s.header.is_valid(now_ns) && s.header.kind() == ValueKind::Frame)
            .map(|s| CameraView {
                writer: s.header.writer_name.as_str().to_owned(),
                rate_hz: round(s.header.rate_hz, 1),
            });
        let mut rows: Vec<EntryRow> = entries.iter().map(|s| row(s, now_ns)).collect();
        rows.sort_by(|a, b| a.key.cmp(&b.key));
        Self {
            board: BoardView {
                connected: true,
                domain: domain.to_owned(),
            },
            speaking: matches!(value(keys::SPEAKING), Some(Value::Bool(true))),
            name,
            face,
            dialogue,
            camera,
            entries: rows,
        }
    }

    /// Whether `other` shows the same name, face, dialogue and camera presence: a change there is pushed at
    /// once, while ages and rates in the table are refreshed at a slower pace.
    pub fn same_view(&self, other: &Self) -> bool {
        self.board.connected == other.board.connected
            && self.name == other.name
            && self.speaking == other.speaking
            && self.face == other.face
            && self.dialogue == other.dialogue
            && self.camera.is_some() == other.camera.is_some()
            && self.entries.len() == other.entries.len()
    }
}

fn round(x: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (x * f).round() / f
}

fn row(s: &EntrySlot, now_ns: u64) -> EntryRow {
    let h = &s.header;
    let valid = h.is_valid(now_ns);
    let kind = h.kind();
    let value = if kind.is_payload() {
        let unit = match kind {
            ValueKind::Frame => "bytes",
            _ => "values",
        };
        format!("{} {unit}", h.payload_len)
    } else {
        match s.small_value(now_ns) {
            Some(v) => shorten(&v.to_string().replace('\t', " → ")),
            None => String::new(),
        }
    };
    EntryRow {
        key: s.key.as_str().to_owned(),
        kind: kind.name(),
        valid,
        age_s: h.age(now_ns).map(|a| round(a, 2)),
        validity_left_s: h.validity_left(now_ns).map(|v| round(v, 2)),
        writes: WritesView {
            priority: h.priority,
            writer: h.writer_name.as_str().to_owned(),
            writer_pid: h.writer_pid,
            rate_hz: round(h.rate_hz, 1),
            seq: h.seq,
        },
        value,
    }
}

fn shorten(s: &str) -> String {
    if s.chars().count() <= VALUE_CHARS {
        s.to_owned()
    } else {
        let mut t: String = s.chars().take(VALUE_CHARS - 1).collect();
        t.push('…');
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::{KeyName, Label};

    fn slot(key: &str, value: Value, written_ns: u64, expires_ns: u64) -> EntrySlot {
        let mut s = EntrySlot::empty();
        s.key = KeyName::new(key).unwrap();
        s.header.seq = 1;
        s.header.kind = value.kind() as u8;
        s.header.written_ns = written_ns;
        s.header.expires_ns = expires_ns;
        s.header.priority = 1.0;
        s.header.writer_name = Label::new("controller");
        s.value = value.encode().unwrap();
        s
    }

    #[test]
    fn the_name_shows_while_valid_and_goes_when_it_expires() {
        let e = [slot(keys::NAME, "cup".into(), 1_000, 2_000_000_000)];
        let st = PageState::from_entries("d", &e, 1_000_000_000);
        assert_eq!(st.name.as_deref(), Some("cup"));
        assert_eq!(st.entries[0].validity_left_s, Some(1.0));
        let later = PageState::from_entries("d", &e, 2_000_000_000);
        assert_eq!(later.name, None);
        assert!(!later.entries[0].valid);
        assert!(!st.same_view(&later));
    }

    #[test]
    fn face_dialogue_and_speaking_are_read() {
        let face = Face {
            mouth: Mouth::Open,
            expression: 1,
        };
        let e = [
            slot(keys::FACE, face.into(), 1, 0),
            slot(keys::DIALOGUE, "What is this?\tThis is a cup.".into(), 1, 0),
            slot(keys::SPEAKING, true.into(), 1, 0),
        ];
        let st = PageState::from_entries("d", &e, 10);
        assert_eq!(
            st.face,
            Some(FaceView {
                mouth: "open",
                expression: "happy"
            })
        );
        let d = st.dialogue.clone().unwrap();
        assert_eq!(
            (d.heard.as_str(), d.replied.as_str()),
            ("What is this?", "This is a cup.")
        );
        assert!(st.speaking);
        assert!(st.camera.is_none(), "no camera entry: no camera");
        assert_eq!(st.entries[0].value, "What is this? → This is a cup.");
        assert_eq!(st.entries[0].validity_left_s, None);
    }

    #[test]
    fn long_values_are_shortened() {
        let long = "x".repeat(200);
        assert_eq!(shorten(&long).chars().count(), VALUE_CHARS);
        assert_eq!(DialogueView::parse("just heard").replied, "");
    }
}
