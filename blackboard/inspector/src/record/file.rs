//! The recording's own thread: MCAP serialisation, compression and the disk. The recorder's thread only copies
//! each write out of shared memory and hands it over here, so a chunk being compressed or a disk that stalls
//! never keeps it from the queues it must empty in time.

use std::fs::File;
use std::io::BufWriter;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::thread::JoinHandle;

use anyhow::Context;

use crate::entry::Record;
use crate::mcap_file::RecordingWriter;

/// Writes waiting for the file: about 60 MB of 640×480 frames, 2 s of one camera. A disk slower than that for
/// longer makes the recorder wait here, fall behind the channels and count what it then misses.
const QUEUED: usize = 64;

enum ToFile {
    Record(Record),
    /// End the current chunk and hand it to the file.
    Flush,
}

/// What reached the file.
#[derive(Debug, Default, Clone, Copy)]
pub struct Written {
    /// Entries written.
    pub entries: u64,
    /// Their messages' bytes before compression.
    pub bytes: u64,
}

/// The thread that writes a recording.
pub struct FileThread {
    to_file: SyncSender<ToFile>,
    thread: JoinHandle<(Written, anyhow::Result<()>)>,
}

impl FileThread {
    /// Starts writing into `writer`.
    pub fn start(writer: RecordingWriter<BufWriter<File>>) -> anyhow::Result<Self> {
        let (to_file, from_recorder) = sync_channel(QUEUED);
        let thread = std::thread::Builder::new()
            .name("recording file".into())
            .spawn(move || write_all(writer, &from_recorder))
            .context("start the thread that writes the recording")?;
        Ok(Self { to_file, thread })
    }

    /// Hands one write to the file; an error once the file has failed (its cause comes from [`finish`]).
    ///
    /// [`finish`]: Self::finish
    pub fn write(&self, record: Record) -> anyhow::Result<()> {
        self.send(ToFile::Record(record))
    }

    /// Asks for everything so far to be handed to the file.
    pub fn flush(&self) -> anyhow::Result<()> {
        self.send(ToFile::Flush)
    }

    fn send(&self, what: ToFile) -> anyhow::Result<()> {
        self.to_file
            .send(what)
            .map_err(|_| anyhow::anyhow!("the recording's file writer stopped"))
    }

    /// Writes what is queued and the file's summary and footer; what was written, and how the file ended.
    pub fn finish(self) -> (Written, anyhow::Result<()>) {
        drop(self.to_file);
        match self.thread.join() {
            Ok(done) => done,
            Err(_) => (
                Written::default(),
                Err(anyhow::anyhow!(
                    "the thread that writes the recording panicked"
                )),
            ),
        }
    }
}

fn write_all(
    mut writer: RecordingWriter<BufWriter<File>>,
    from_recorder: &Receiver<ToFile>,
) -> (Written, anyhow::Result<()>) {
    let mut written = Written::default();
    for what in from_recorder {
        let done = match what {
            ToFile::Record(record) => writer.write(&record).map(|bytes| {
                written.entries += 1;
                written.bytes += bytes as u64;
            }),
            ToFile::Flush => writer.flush(),
        };
        if let Err(e) = done {
            // Whatever reached the file is whole up to its last flushed chunk.
            return (written, Err(e.context("write the recording")));
        }
    }
    let done = writer.finish().context("finish the recording");
    (written, done)
}
