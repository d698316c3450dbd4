//! What the robot answers: one parsed command and the feature vector in view in, one reply out, with the
//! memory and its file kept in step (every change is saved before the reply is given).
//!
//! Feature dimension policy: a memory holds features of one dimension, the one of the vision model that taught
//! it. Features of another dimension are never mixed in: a teaching or question with them is refused with a
//! spoken explanation and the memory and its file stay as they are. Only an *empty* memory adopts the dimension
//! of the first feature taught, since nothing can be lost then.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use grammar::{Command, Ignored};
use memory::{
    decodable_names, Answer, AssociationMemory, Associations, MemoryConfig, MemoryError,
    MemoryStore, NoIdea, StoreError, ViewSelection, ViewsTaught,
};

/// The dimension tried first when a memory file is loaded, and the dimension of a new empty memory: the
/// paper's ViT-S CLS feature. A file of another dimension is loaded with its own.
pub const DEFAULT_DIM: usize = 384;

/// The sentences the robot says.
pub mod phrases {
    /// After a teaching, correction or forgetting.
    pub const OK: &str = "O.K.";
    /// When the memory does not know the object.
    pub const NO_IDEA: &str = "I have no idea.";
    /// When there is no valid feature vector (camera or perception not running, or nothing usable in view).
    pub const CANNOT_SEE: &str = "I cannot see anything.";
    /// When the features in view come from another vision model than the memory's.
    pub const OTHER_MODEL: &str =
        "My memory was made with another vision model. I cannot use it with this one.";
    /// When a name was too long to be a name.
    pub const NAME_TOO_LONG: &str = "That name is too long for me.";
    /// When one utterance held several commands.
    pub const ONE_AT_A_TIME: &str = "Please tell me one thing at a time.";
    /// When the memory refused a name it was given.
    pub const BAD_NAME: &str = "I cannot use that name.";
    /// When everything was forgotten.
    pub const FORGOT_ALL: &str = "O.K. I have forgotten everything.";
    /// Added when a change could not be written to the memory file.
    pub const NOT_SAVED: &str = "But I could not save my memory.";

    /// "This is a cup." / "This is an apple."
    pub fn this_is(name: &str) -> String {
        format!("This is {} {name}.", article(name))
    }

    /// "O.K. I have forgotten the cup."
    pub fn forgot(name: &str) -> String {
        format!("O.K. I have forgotten the {name}.")
    }

    /// "I do not know any cup."
    pub fn unknown(name: &str) -> String {
        format!("I do not know any {name}.")
    }

    fn article(name: &str) -> &'static str {
        match name.chars().next() {
            Some('a' | 'e' | 'i' | 'o' | 'u' | 'A' | 'E' | 'I' | 'O' | 'U') => "an",
            _ => "a",
        }
    }
}

/// What happened, for the log.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A name was associated with the view.
    Taught {
        /// The name.
        name: String,
        /// It was a correction.
        corrected: bool,
        /// Keys stored afterwards.
        keys: usize,
        /// Views offered (the one in view and the earlier frames of the sentence) and keys they added.
        views: ViewsTaught,
    },
    /// The memory named the view.
    Answered {
        /// The name.
        name: String,
        /// The memory's confidence.
        confidence: f32,
    },
    /// The memory had no idea.
    NoIdea {
        /// Why.
        reason: NoIdea,
    },
    /// No valid features.
    CannotSee,
    /// The features cannot be used (NaN, all zeros).
    BadFeature {
        /// The memory's complaint.
        error: MemoryError,
    },
    /// The features have another dimension than the memory's.
    OtherModel {
        /// The memory's dimension.
        memory_dim: usize,
        /// The dimension seen.
        seen_dim: usize,
    },
    /// The memory refused the name.
    BadName {
        /// The memory's complaint.
        error: MemoryError,
    },
    /// A name was forgotten.
    Forgot {
        /// The name.
        name: String,
        /// Keys removed.
        keys: usize,
    },
    /// "Forget X" for a name not known.
    Unknown {
        /// The name.
        name: String,
    },
    /// Everything was forgotten.
    ForgotAll {
        /// Keys removed.
        keys: usize,
    },
    /// The utterance was not a command.
    Ignored {
        /// Why.
        reason: Ignored,
    },
}

/// What to do with the `name` entry after a reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ShownName {
    /// Write this name (the one just said or learned).
    Show(String),
    /// Invalidate it: the robot said it does not know.
    Clear,
    /// Leave it as it is.
    Leave,
}

/// The robot's reply to one command.
#[derive(Debug, Clone, PartialEq)]
pub struct Reply {
    /// The sentence to say; `None` to stay silent (remarks that are not commands).
    pub say: Option<String>,
    /// What the `name` entry should show.
    pub name: ShownName,
    /// What happened.
    pub event: Event,
    /// `Some` when the memory changed: whether saving it succeeded (the error text if not).
    pub saved: Option<Result<(), String>>,
    /// Time spent in the memory (teach, ask, forget), saving excluded.
    pub memory_time: Duration,
    /// Time spent saving the memory file.
    pub save_time: Duration,
}

impl Reply {
    fn new(say: Option<String>, name: ShownName, event: Event) -> Self {
        Self {
            say,
            name,
            event,
            saved: None,
            memory_time: Duration::ZERO,
            save_time: Duration::ZERO,
        }
    }

    fn silent(event: Event) -> Self {
        Self::new(None, ShownName::Leave, event)
    }

    fn saying(say: impl Into<String>, event: Event) -> Self {
        Self::new(Some(say.into()), ShownName::Leave, event)
    }
}

/// What [`Replies::open`] found on disk.
#[derive(Debug, Clone, PartialEq)]
pub enum Loaded {
    /// No memory file yet: an empty memory.
    Fresh,
    /// The file was loaded.
    Restored {
        /// Names known.
        names: usize,
        /// Keys stored.
        keys: usize,
        /// Feature dimension.
        dim: usize,
    },
    /// The file was damaged; it was moved aside and the memory starts empty.
    Quarantined {
        /// Where the damaged file now is.
        moved_to: PathBuf,
        /// What was wrong with it.
        detail: String,
    },
}

/// Why the dialogue cannot start.
#[derive(Debug, thiserror::Error)]
pub enum DialogueError {
    /// The memory file cannot be read, written or moved aside, or is of an unknown format version.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The memory configuration or the stored set is unusable.
    #[error("cannot build the association memory: {0}")]
    Memory(#[from] MemoryError),
}

/// The controller's memory, its file and its way of answering.
pub struct Replies {
    config: MemoryConfig,
    memory: Box<dyn AssociationMemory>,
    store: MemoryStore,
    views: ViewSelection,
}

impl Replies {
    /// Loads the memory file of `store` (a missing file is an empty memory; a damaged one is moved aside with
    /// [`MemoryStore::quarantine`] and the memory starts empty) and builds the memory `config` describes.
    /// With `forget_all` the memory is emptied and the empty memory saved.
    pub fn open(
        config: MemoryConfig,
        store: MemoryStore,
        forget_all: bool,
    ) -> Result<(Self, Loaded), DialogueError> {
        let (set, loaded) = match load_any_dimension(&store) {
            Ok(Some(set)) => {
                let loaded = Loaded::Restored {
                    names: set.vocabulary().len(),
                    keys: set.len(),
                    dim: set.dim(),
                };
                (set, loaded)
            }
            Ok(None) => (Associations::new(DEFAULT_DIM)?, Loaded::Fresh),
            Err(StoreError::Corrupt { detail, .. }) => {
                let moved_to = store.quarantine()?;
                let loaded = Loaded::Quarantined { moved_to, detail };
                (Associations::new(DEFAULT_DIM)?, loaded)
            }
            Err(e) => return Err(e.into()),
        };
        let memory = config.build(set)?;
        let views = match config {
            // The paper teaches from the frame in view; its profile stays the paper's.
            MemoryConfig::Paper(_) => ViewSelection::one_view(),
            MemoryConfig::Default(_) => ViewSelection::default(),
        };
        let mut replies = Self {
            config,
            memory,
            store,
            views,
        };
        if forget_all {
            replies.memory.forget_all();
            replies.store.save(replies.memory.associations())?;
        }
        Ok((replies, loaded))
    }

    /// The memory.
    pub fn memory(&self) -> &dyn AssociationMemory {
        &*self.memory
    }

    /// The memory file.
    pub fn store(&self) -> &MemoryStore {
        &self.store
    }

    /// How a teaching chooses among the views it is offered.
    pub fn view_selection(&self) -> &ViewSelection {
        &self.views
    }

    /// Sets how a teaching chooses among its views (`ViewSelection::one_view()`: the view in sight only).
    pub fn set_view_selection(&mut self, views: ViewSelection) {
        self.views = views;
    }

    /// Carries out `command` for the object whose features are `seen` (`None`: no valid features).
    pub fn handle(&mut self, command: &Command, seen: Option<&[f32]>) -> Reply {
        self.handle_seen(command, seen, &[])
    }

    /// Like [`handle`](Self::handle), with `earlier`: the features of the frames seen while the command was
    /// said, oldest first, which a teaching or correction may store beside `seen` (see
    /// [`memory::select_views`]); features of another dimension than `seen` are left out.
    pub fn handle_seen(
        &mut self,
        command: &Command,
        seen: Option<&[f32]>,
        earlier: &[&[f32]],
    ) -> Reply {
        match command {
            Command::Teach { name } => self.learn(name.as_str(), false, seen, earlier),
            Command::Correct { name } => self.learn(name.as_str(), true, seen, earlier),
            Command::Ask => self.ask(seen),
            Command::Forget { name } => self.forget(name.as_str()),
            Command::ForgetAll => self.forget_all(),
            Command::Ignore { reason } => ignored(reason),
        }
    }

    fn learn(
        &mut self,
        name: &str,
        corrected: bool,
        seen: Option<&[f32]>,
        earlier: &[&[f32]],
    ) -> Reply {
        let Some(feature) = seen else {
            return Reply::saying(phrases::CANNOT_SEE, Event::CannotSee);
        };
        if feature.len() != self.memory.dim() {
            if !self.memory.is_empty() {
                return self.other_model(feature.len());
            }
            // Nothing stored, nothing to lose: the memory takes the dimension of the model in use.
            match self.config.build_empty(feature.len()) {
                Ok(memory) => {
                    tracing::info!(
                        from = self.memory.dim(),
                        to = feature.len(),
                        "empty memory takes the feature dimension of the vision model in use"
                    );
                    self.memory = memory;
                }
                Err(error) => {
                    return Reply::saying(phrases::CANNOT_SEE, Event::BadFeature { error })
                }
            }
        }
        let started = Instant::now();
        let mut views: Vec<&[f32]> = earlier
            .iter()
            .copied()
            .filter(|v| v.len() == feature.len())
            .collect();
        views.push(feature);
        let result =
            memory::teach_views(self.memory.as_mut(), name, &views, corrected, &self.views);
        let memory_time = started.elapsed();
        let mut reply = match result {
            Ok(views) => {
                self.warn_past_capacity();
                let event = Event::Taught {
                    name: name.to_owned(),
                    corrected,
                    keys: self.memory.len(),
                    views,
                };
                let mut reply = Reply::saying(phrases::OK, event);
                reply.name = ShownName::Show(name.to_owned());
                self.save_into(&mut reply);
                reply
            }
            Err(error @ (MemoryError::NonFinite { .. } | MemoryError::ZeroFeature)) => {
                Reply::saying(phrases::CANNOT_SEE, Event::BadFeature { error })
            }
            Err(MemoryError::WrongDimension { got, .. }) => self.other_model(got),
            Err(error) => Reply::saying(phrases::BAD_NAME, Event::BadName { error }),
        };
        reply.memory_time = memory_time;
        reply
    }

    fn ask(&self, seen: Option<&[f32]>) -> Reply {
        let Some(feature) = seen else {
            return Reply::saying(phrases::CANNOT_SEE, Event::CannotSee);
        };
        if self.memory.is_empty() {
            let mut reply = Reply::saying(
                phrases::NO_IDEA,
                Event::NoIdea {
                    reason: NoIdea::Empty,
                },
            );
            reply.name = ShownName::Clear;
            return reply;
        }
        if feature.len() != self.memory.dim() {
            return self.other_model(feature.len());
        }
        let started = Instant::now();
        let answer = self.memory.ask(feature);
        let memory_time = started.elapsed();
        let mut reply = match answer {
            Ok(Answer::Name { name, confidence }) => {
                let mut reply = Reply::saying(
                    phrases::this_is(&name),
                    Event::Answered {
                        name: name.clone(),
                        confidence,
                    },
                );
                reply.name = ShownName::Show(name);
                reply
            }
            Ok(Answer::NoIdea { reason }) => {
                let mut reply = Reply::saying(phrases::NO_IDEA, Event::NoIdea { reason });
                reply.name = ShownName::Clear;
                reply
            }
            Err(MemoryError::WrongDimension { got, .. }) => self.other_model(got),
            Err(error) => Reply::saying(phrases::CANNOT_SEE, Event::BadFeature { error }),
        };
        reply.memory_time = memory_time;
        reply
    }

    fn forget(&mut self, name: &str) -> Reply {
        let started = Instant::now();
        let keys = self.memory.forget(name);
        let memory_time = started.elapsed();
        let mut reply = if keys == 0 {
            Reply::saying(
                phrases::unknown(name),
                Event::Unknown {
                    name: name.to_owned(),
                },
            )
        } else {
            let mut reply = Reply::saying(
                phrases::forgot(name),
                Event::Forgot {
                    name: name.to_owned(),
                    keys,
                },
            );
            reply.name = ShownName::Clear;
            self.save_into(&mut reply);
            reply
        };
        reply.memory_time = memory_time;
        reply
    }

    fn forget_all(&mut self) -> Reply {
        let keys = self.memory.len();
        let started = Instant::now();
        self.memory.forget_all();
        let mut reply = Reply::saying(phrases::FORGOT_ALL, Event::ForgotAll { keys });
        reply.memory_time = started.elapsed();
        reply.name = ShownName::Clear;
        self.save_into(&mut reply);
        reply
    }

    fn other_model(&self, seen_dim: usize) -> Reply {
        Reply::saying(
            phrases::OTHER_MODEL,
            Event::OtherModel {
                memory_dim: self.memory.dim(),
                seen_dim,
            },
        )
    }

    /// Saves the memory; a failure is reported in the reply and said aloud, and the change stays in the
    /// running memory (the next change saves everything again).
    fn save_into(&self, reply: &mut Reply) {
        let started = Instant::now();
        let saved = self
            .store
            .save(self.memory.associations())
            .map_err(|e| e.to_string());
        reply.save_time = started.elapsed();
        if saved.is_err() {
            if let Some(say) = &mut reply.say {
                say.push(' ');
                say.push_str(phrases::NOT_SAVED);
            }
        }
        reply.saved = Some(saved);
    }

    fn warn_past_capacity(&self) {
        if let MemoryConfig::Paper(paper) = &self.config {
            let capacity = decodable_names(paper.phi);
            let names = self.memory.names().len();
            if names > capacity {
                tracing::warn!(
                    names,
                    capacity,
                    phi = paper.phi,
                    "the paper's memory cannot answer names past its capacity; use --memory-kind default"
                );
            }
        }
    }
}

/// Loads the file with the default dimension, or with the dimension the file says it has.
fn load_any_dimension(store: &MemoryStore) -> Result<Option<Associations>, StoreError> {
    match store.load(DEFAULT_DIM) {
        Err(StoreError::WrongDimension { found, .. }) => store.load(found),
        other => other,
    }
}

fn ignored(reason: &Ignored) -> Reply {
    let event = Event::Ignored {
        reason: reason.clone(),
    };
    match reason {
        Ignored::NameTooLong { .. } => Reply::saying(phrases::NAME_TOO_LONG, event),
        Ignored::Ambiguous => Reply::saying(phrases::ONE_AT_A_TIME, event),
        // Remarks, silence, questions and run-away transcripts get no answer: the robot should not talk over
        // everything it overhears.
        Ignored::Empty
        | Ignored::TooLong { .. }
        | Ignored::NotACommand
        | Ignored::NoName
        | Ignored::Question => Reply::silent(event),
    }
}

#[cfg(test)]
mod tests;
