//! Frames, features and audio from Python: read as read-only NumPy arrays over the shared-memory sample itself,
//! written from NumPy arrays into a loaned sample.
//!
//! An array read holds its sample through its base object ([`Payload`]); the sample is released when the last
//! array (or view of it) is gone. While held, a sample counts against its channel's 4 borrowed samples, so an
//! agent keeps only the frames it is working on (copy with `numpy.array(frame)` to keep one longer).

use std::collections::HashMap;
use std::sync::Arc;

use blackboard::{PayloadReader, PayloadWriter, SharedPayload, Space};
use numpy::ndarray::{ArrayView1, ArrayView3};
use numpy::npyffi::NPY_ARRAY_WRITEABLE;
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use shared::payload::{
    Audio, AudioHeader, FeatureHeader, Features, Frame, FrameHeader, PayloadType,
};
use shared::{clock, keys, ValueKind};

use crate::errors::{bad, OrPy};
use crate::held::{Held, OnThread, Returns};
use crate::space::{options_of, outcome, PySpace};
use crate::wait::without_gil;

type Readers<P> = HashMap<String, PayloadReader<'static, P>>;
type Writers<P> = HashMap<String, PayloadWriter<'static, P>>;

/// A space's payload readers and writers, one per key, made on first use and kept (a reader must stay
/// subscribed to receive the samples that become current).
#[derive(Default)]
pub struct Ports {
    frames_in: Readers<Frame>,
    features_in: Readers<Features>,
    audio_in: Readers<Audio>,
    frames_out: Writers<Frame>,
    features_out: Writers<Features>,
    audio_out: Writers<Audio>,
    /// Samples whose last array went on another thread, released here before each read.
    returns: Arc<Returns>,
}

impl Ports {
    /// Opens the reader of `key` now when the key is declared as a payload kind, so that it receives the writes
    /// that follow (see `PySpace::trigger`).
    pub fn subscribe(&mut self, space: &Space, key: &str) -> PyResult<()> {
        match keys::spec(key).map(|s| s.kind) {
            Some(ValueKind::Frame) => reader(&mut self.frames_in, space, key).map(drop),
            Some(ValueKind::Features) => reader(&mut self.features_in, space, key).map(drop),
            Some(ValueKind::Audio) => reader(&mut self.audio_in, space, key).map(drop),
            _ => Ok(()),
        }
    }
}

impl Drop for Ports {
    fn drop(&mut self) {
        self.returns.close();
    }
}

/// Extends the space's borrow to the life of the ports.
///
/// SAFETY (for the callers): the ports live in the `PySpace` whose `Rc<Space>` they borrow, declared before it
/// and so dropped before it; the space is never moved (it is behind the `Rc`) nor borrowed mutably.
unsafe fn for_ports(space: &Space) -> &'static Space {
    unsafe { &*(space as *const Space) }
}

/// The port of `key` in `map`, made by `make` on first use.
fn port<'m, T>(
    map: &'m mut HashMap<String, T>,
    space: &Space,
    key: &str,
    make: impl FnOnce(&'static Space) -> blackboard::Result<T>,
) -> PyResult<&'m mut T> {
    if !map.contains_key(key) {
        // SAFETY: see `for_ports`.
        let made = make(unsafe { for_ports(space) }).or_py()?;
        map.insert(key.to_owned(), made);
    }
    map.get_mut(key)
        .ok_or_else(|| bad(format!("no port of {key}")))
}

fn reader<'m, P: PayloadType>(
    map: &'m mut Readers<P>,
    space: &Space,
    key: &str,
) -> PyResult<&'m mut PayloadReader<'static, P>> {
    port(map, space, key, |s| s.payload_reader::<P>(key))
}

/// Publishes `src` with `header` through `writer` (one copy, into the loaned sample) and returns the verdict.
///
/// The wait for the daemon's verdict runs without the GIL, like every other wait, so other Python threads (a
/// capture thread, a model's) run meanwhile. The copy runs with it: no Python thread can write into the array
/// while it is copied.
fn publish<P: PayloadType>(
    py: Python<'_>,
    writer: &mut PayloadWriter<'static, P>,
    src: &Bound<'_, PyArrayDyn<P::Elem>>,
    header: P::Header,
    options: blackboard::WriteOptions,
) -> PyResult<Py<PyAny>>
where
    P::Elem: numpy::Element,
{
    let readonly = src.try_readonly().map_err(|e| bad(e.to_string()))?;
    let src = readonly.as_array();
    let verdict = without_gil(py, || {
        writer.write_with(src.len(), options, |h, elems| {
            let tag = *P::tag(h);
            *h = header;
            *P::tag_mut(h) = tag;
            Python::attach(|_| fill_from(elems, &src));
        })
    })
    .or_py()?;
    outcome(py, verdict)
}

/// The shared-memory sample under an array read from the blackboard: the array's `base`. It holds the sample
/// while any array over it lives, and tells what the payload's header and entry say (on the thread that read
/// it; the last array may go on any thread, see [`crate::held`]).
#[pyclass(module = "whatisthis")]
pub struct Payload {
    held: OnThread,
}

impl Payload {
    fn entry(&self) -> PyResult<shared::EntryHeader> {
        Ok(match self.held.get()? {
            Held::Frame(p) => *p.view().entry(),
            Held::Features(p) => *p.view().entry(),
            Held::Audio(p) => *p.view().entry(),
        })
    }

    fn tag(&self) -> PyResult<shared::payload::PayloadTag> {
        Ok(match self.held.get()? {
            Held::Frame(p) => *Frame::tag(p.view().header()),
            Held::Features(p) => *Features::tag(p.view().header()),
            Held::Audio(p) => *Audio::tag(p.view().header()),
        })
    }
}

#[pymethods]
impl Payload {
    /// The payload's header as a dict (a frame's width, height, frame_seq, captured_ns; features' dim,
    /// frame_seq, frame_captured_ns, model; audio's sample_rate, candidate, start_ns, end_ns), with the writer's
    /// tag (origin, seq, written_ns).
    #[getter]
    fn header<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let held = self.held.get()?;
        let fields: Vec<(&str, u64)> = match held {
            Held::Frame(p) => {
                let h = p.view().header();
                let (width, height, format) = (h.width.into(), h.height.into(), h.format.into());
                vec![("width", width), ("height", height), ("format", format)]
                    .into_iter()
                    .chain([("frame_seq", h.frame_seq), ("captured_ns", h.captured_ns)])
                    .collect()
            }
            Held::Features(p) => {
                let h = p.view().header();
                let at = [
                    ("frame_seq", h.frame_seq),
                    ("frame_captured_ns", h.frame_captured_ns),
                ];
                std::iter::once(("dim", h.dim.into())).chain(at).collect()
            }
            Held::Audio(p) => {
                let h = p.view().header();
                let (rate, candidate) = (h.sample_rate.into(), h.candidate.into());
                let span = [("start_ns", h.start_ns), ("end_ns", h.end_ns)];
                [("sample_rate", rate), ("candidate", candidate)]
                    .into_iter()
                    .chain(span)
                    .collect()
            }
        };
        let d = PyDict::new(py);
        for (name, value) in fields {
            d.set_item(name, value)?;
        }
        if let Held::Features(p) = held {
            d.set_item("model", p.view().header().model.as_str())?;
        }
        let tag = self.tag()?;
        d.set_item("origin", tag.origin)?;
        d.set_item("seq", tag.seq)?;
        d.set_item("written_ns", tag.written_ns)?;
        Ok(d)
    }

    /// The entry's sequence number when this payload was current.
    #[getter]
    fn entry_seq(&self) -> PyResult<u64> {
        Ok(self.entry()?.seq)
    }

    /// When the daemon accepted the write that made it current (monotonic ns, as `time.monotonic_ns()`).
    #[getter]
    fn accepted_ns(&self) -> PyResult<u64> {
        Ok(self.entry()?.written_ns)
    }

    /// The priority it was written with.
    #[getter]
    fn priority(&self) -> PyResult<f64> {
        Ok(self.entry()?.priority)
    }

    /// The writing agent's name.
    #[getter]
    fn writer(&self) -> PyResult<String> {
        Ok(self.entry()?.writer_name.as_str().to_owned())
    }
}

/// Makes `array` read-only: it is a view of memory other processes read too.
fn freeze<T, D>(array: &Bound<'_, numpy::PyArray<T, D>>) {
    // SAFETY: the array was just made here and is not shared yet; clearing the flag is always allowed.
    unsafe { (*array.as_array_ptr()).fields.flags &= !NPY_ARRAY_WRITEABLE };
}

/// The array over a held sample: `view` gives the elements' view from the payload the base holds.
fn array_over<'py, T: numpy::Element, D: numpy::ndarray::Dimension>(
    py: Python<'py>,
    held: Held,
    returns: &Arc<Returns>,
    view: impl FnOnce(&Held) -> PyResult<numpy::ndarray::ArrayView<'_, T, D>>,
) -> PyResult<Bound<'py, PyAny>> {
    let held = OnThread::new(held, returns);
    let base = Bound::new(py, Payload { held })?;
    let payload = base.borrow();
    let elems = view(payload.held.get()?)?;
    // SAFETY: the elements are the sample's, held by `base` until the array (its base) is gone; the sample is
    // never moved or reused while held.
    let array = unsafe { numpy::PyArray::borrow_from_array(&elems, base.clone().into_any()) };
    freeze(&array);
    Ok(array.into_any())
}

/// Extracts a NumPy array of element type `T`, or says what was expected and what came.
fn array_arg<'py, T: numpy::Element>(
    value: &Bound<'py, PyAny>,
    what: &str,
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    value.cast::<PyArrayDyn<T>>().cloned().map_err(|_| {
        let got = match (value.getattr("dtype"), value.getattr("shape")) {
            (Ok(dtype), Ok(shape)) => format!("an array of {dtype} with shape {shape}"),
            _ => format!(
                "a {}",
                value
                    .get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_default()
            ),
        };
        bad(format!("{what}, not {got}"))
    })
}

/// Copies `src` (any strides) into `dst`, of the same length.
fn fill_from<T: Copy>(dst: &mut [T], src: &numpy::ndarray::ArrayViewD<'_, T>) {
    match src.as_slice() {
        Some(s) => dst.copy_from_slice(s),
        None => dst.iter_mut().zip(src.iter()).for_each(|(d, s)| *d = *s),
    }
}

/// An array read from the blackboard, or `None` when the entry is not valid.
type MaybeArray<'py> = PyResult<Option<Bound<'py, PyAny>>>;

/// The current payload of a one-dimensional kind (features, audio) as an array over its sample.
fn read_vector<'py, P: PayloadType>(
    py: Python<'py>,
    reader: &mut PayloadReader<'static, P>,
    returns: &Arc<Returns>,
    hold: fn(SharedPayload<P>) -> Held,
) -> MaybeArray<'py>
where
    P::Elem: numpy::Element,
{
    let Some(p) = reader.latest_shared().or_py()? else {
        return Ok(None);
    };
    let array = array_over(py, hold(p), returns, |held| {
        held.shared::<P>()
            .map(|p| ArrayView1::from(p.view().data()))
            .ok_or_else(|| bad("not this kind of payload"))
    })?;
    Ok(Some(array))
}

fn now_or(ns: Option<u64>) -> u64 {
    ns.unwrap_or_else(clock::now_ns)
}

#[pymethods]
impl PySpace {
    /// The current frame of `key` as a read-only H×W×3 uint8 array over the camera's shared-memory sample (no
    /// copy), or `None` if the entry is not valid. `frame.base` is the `Payload` (header, entry).
    #[pyo3(signature = (key = keys::CAMERA))]
    fn read_frame<'py>(
        &mut self,
        py: Python<'py>,
        key: &str,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.ports.returns.release();
        let current = reader(&mut self.ports.frames_in, self.space.get(), key)?;
        let Some(p) = current.latest_shared().or_py()? else {
            return Ok(None);
        };
        let array = array_over(py, Held::Frame(p), &self.ports.returns, |held| {
            let Held::Frame(p) = held else {
                return Err(bad("not a frame"));
            };
            let (h, data) = (p.view().header(), p.view().data());
            h.check(data.len())
                .map_err(|e| bad(format!("frame of {key}: {e}")))?;
            let shape = (h.height as usize, h.width as usize, 3);
            ArrayView3::from_shape(shape, &data[..h.byte_len()])
                .map_err(|e| bad(format!("frame of {key}: {e}")))
        })?;
        Ok(Some(array))
    }

    /// The current feature vector of `key` as a read-only float32 array over the sample, or `None`.
    #[pyo3(signature = (key = keys::FEATURES))]
    fn read_features<'py>(&mut self, py: Python<'py>, key: &str) -> MaybeArray<'py> {
        self.ports.returns.release();
        let features = reader(&mut self.ports.features_in, self.space.get(), key)?;
        read_vector(py, features, &self.ports.returns, Held::Features)
    }

    /// The current audio of `key` (an utterance) as a read-only int16 array over the sample, or `None`.
    #[pyo3(signature = (key = keys::AUDIO))]
    fn read_audio<'py>(&mut self, py: Python<'py>, key: &str) -> MaybeArray<'py> {
        self.ports.returns.release();
        let audio = reader(&mut self.ports.audio_in, self.space.get(), key)?;
        read_vector(py, audio, &self.ports.returns, Held::Audio)
    }

    /// Writes a frame: `frame` is an H×W×3 uint8 array (RGB), copied once into a sample loaned from this
    /// process's shared memory, which readers then read in place. Returns `Accepted` or `Refused`.
    #[pyo3(signature = (frame, frame_seq = None, captured_ns = None, key = keys::CAMERA, validity = None, priority = 1.0))]
    #[allow(clippy::too_many_arguments)]
    fn write_frame(
        &mut self,
        py: Python<'_>,
        frame: &Bound<'_, PyAny>,
        frame_seq: Option<u64>,
        captured_ns: Option<u64>,
        key: &str,
        validity: Option<f64>,
        priority: f64,
    ) -> PyResult<Py<PyAny>> {
        let what = "write_frame takes a uint8 array of shape (height, width, 3)";
        let array = array_arg::<u8>(frame, what)?;
        let shape = array.shape().to_vec();
        let (height, width) = match shape[..] {
            [h, w, 3] if h > 0 && w > 0 => (h, w),
            _ => return Err(bad(format!("{what}, not shape {shape:?}"))),
        };
        let (Ok(h32), Ok(w32)) = (u32::try_from(height), u32::try_from(width)) else {
            return Err(bad(format!("frame of {width}×{height} is too large")));
        };
        let header = FrameHeader::rgb(w32, h32, frame_seq.unwrap_or(0), now_or(captured_ns));
        let out = port(&mut self.ports.frames_out, self.space.get(), key, |s| {
            s.payload_writer::<Frame>(key)
        })?;
        publish(py, out, &array, header, options_of(key, validity, priority))
    }

    /// Writes a feature vector (1-D float32) with the frame it came from and the model's name.
    #[pyo3(signature = (features, model = "", frame_seq = 0, frame_captured_ns = 0, key = keys::FEATURES, validity = None, priority = 1.0))]
    #[allow(clippy::too_many_arguments)]
    fn write_features(
        &mut self,
        py: Python<'_>,
        features: &Bound<'_, PyAny>,
        model: &str,
        frame_seq: u64,
        frame_captured_ns: u64,
        key: &str,
        validity: Option<f64>,
        priority: f64,
    ) -> PyResult<Py<PyAny>> {
        let array = array_arg::<f32>(features, "write_features takes a 1-D float32 array")?;
        if array.ndim() != 1 {
            return Err(bad(format!(
                "write_features takes a 1-D float32 array, not shape {:?}",
                array.shape()
            )));
        }
        let dim = u32::try_from(array.len()).map_err(|_| bad("feature vector too long"))?;
        let header = FeatureHeader::new(dim, frame_seq, frame_captured_ns, model);
        let out = port(&mut self.ports.features_out, self.space.get(), key, |s| {
            s.payload_writer::<Features>(key)
        })?;
        publish(py, out, &array, header, options_of(key, validity, priority))
    }

    /// Writes audio: 1-D int16 samples at `sample_rate` Hz (an utterance from `start_ns` to `end_ns`, monotonic
    /// ns; by default ending now).
    #[pyo3(signature = (samples, sample_rate = 16000, start_ns = None, end_ns = None, key = keys::AUDIO, validity = None, priority = 1.0))]
    #[allow(clippy::too_many_arguments)]
    fn write_audio(
        &mut self,
        py: Python<'_>,
        samples: &Bound<'_, PyAny>,
        sample_rate: u32,
        start_ns: Option<u64>,
        end_ns: Option<u64>,
        key: &str,
        validity: Option<f64>,
        priority: f64,
    ) -> PyResult<Py<PyAny>> {
        let array = array_arg::<i16>(samples, "write_audio takes a 1-D int16 array")?;
        if array.ndim() != 1 || sample_rate == 0 {
            return Err(bad(format!(
                "write_audio takes a 1-D int16 array and a sample rate > 0, not shape {:?} at {sample_rate} Hz",
                array.shape()
            )));
        }
        let end = now_or(end_ns);
        let length_ns = (array.len() as u64).saturating_mul(1_000_000_000) / u64::from(sample_rate);
        let start = start_ns.unwrap_or(end.saturating_sub(length_ns));
        let header = AudioHeader::new(sample_rate, start, end);
        let out = port(&mut self.ports.audio_out, self.space.get(), key, |s| {
            s.payload_writer::<Audio>(key)
        })?;
        publish(py, out, &array, header, options_of(key, validity, priority))
    }
}
