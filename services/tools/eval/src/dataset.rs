//! Which images an evaluation names and asks about: the two folder layouts, and view angles in file names.
//!
//! - Class folders: `DIR/<class>/<image>`. The first image of each class in name order is named (taught),
//!   every other image of the class is asked.
//! - Split folders: `DIR/<split>/<class>/<image>` (e.g. `train/`, `val/`, `test/`, `iconic/`). The first image
//!   in name order of each class in the enrolment split (`train` unless `--enrol` says otherwise) is named and
//!   every image of the ask split (`test`) is asked.
//!
//! A folder holding only folders whose entries are themselves only folders is the split layout; one whose
//! folders hold image files is the class layout. Files beside the folders (a README, a LICENSE) are ignored.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;

/// How the folder is organised.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Layout {
    /// `DIR/<class>/<image>`.
    Classes,
    /// `DIR/<split>/<class>/<image>`, with the named splits.
    Splits {
        /// Split used for naming.
        enrol: String,
        /// Split whose images are asked.
        ask: String,
    },
}

impl Layout {
    /// One line for reports.
    pub fn describe(&self) -> String {
        match self {
            Layout::Classes => {
                "class folders: first image of each class (name order) named, the others asked".to_owned()
            }
            Layout::Splits { enrol, ask } => format!(
                "split folders: first image of each class in `{enrol}/` (name order) named, every image of `{ask}/` asked"
            ),
        }
    }
}

/// The images of one class: where its named image comes from, and which images are asked.
#[derive(Debug, Clone)]
pub struct Class {
    /// The class name (its folder's name).
    pub name: String,
    /// Candidates for the named image, in name order: the first readable one is named.
    pub enrol: Vec<PathBuf>,
    /// Images asked about; the named image is left out of them when it is among them (class layout).
    pub ask: Vec<PathBuf>,
}

/// What a folder holds that takes no part in the evaluation; the report names it, so that nothing is left out
/// unseen.
#[derive(Debug, Clone, Serialize)]
pub struct LeftOut {
    /// Classes that have asked images but nothing to name them from (their images are left out).
    pub classes_without_enrolment: Vec<String>,
    /// Files in class folders that are not images by their ending.
    pub ignored_files: usize,
}

/// The images of one evaluation, before any is read.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The folder given.
    pub root: PathBuf,
    /// The layout found.
    pub layout: Layout,
    /// Classes that have a candidate for naming, sorted by name.
    pub classes: Vec<Class>,
    /// What the folder holds that takes no part.
    pub left_out: LeftOut,
}

impl Dataset {
    /// Reads the folder `root`, detecting its layout. `enrol` picks the enrolment split of a split layout and
    /// is an error for class folders; `ask` is the split asked about.
    pub fn open(root: &Path, enrol: Option<&str>, ask: &str) -> Result<Self> {
        let top = sorted_entries(root)?;
        let dirs: Vec<&Entry> = top.iter().filter(|e| e.is_dir).collect();
        if dirs.is_empty() {
            bail!(
                "{}: no class folders found; expected DIR/<class>/<image> or DIR/<split>/<class>/<image>",
                root.display()
            );
        }
        let mut splits = 0;
        let mut classes = 0;
        for dir in &dirs {
            let inner = sorted_entries(&dir.path)?;
            let has_images = inner
                .iter()
                .any(|e| !e.is_dir && shared::image_files::is_image_file(&e.path));
            let has_dirs = inner.iter().any(|e| e.is_dir);
            match (has_dirs, has_images) {
                (true, false) => splits += 1,
                (false, true) => classes += 1,
                (true, true) => bail!(
                    "{}: holds both folders and images; a class folder holds images, a split folder holds class folders",
                    dir.path.display()
                ),
                (false, false) => {}
            }
        }
        match (splits > 0, classes > 0) {
            (true, true) => bail!(
                "{}: some folders hold images (classes) and others hold folders (splits); use one layout",
                root.display()
            ),
            (false, false) => bail!("{}: no images found in any folder", root.display()),
            (true, false) => Self::open_splits(root, enrol.unwrap_or("train"), ask),
            (false, true) => {
                if let Some(split) = enrol {
                    bail!(
                        "--enrol {split}: {} has class folders, not split folders; leave --enrol out",
                        root.display()
                    );
                }
                Self::open_classes(root)
            }
        }
    }

    fn open_classes(root: &Path) -> Result<Self> {
        let (by_class, ignored) = read_classes(root)?;
        let classes = by_class
            .into_iter()
            .map(|(name, images)| Class {
                name,
                enrol: images.clone(),
                ask: images,
            })
            .collect();
        Self::finish(root, Layout::Classes, classes, Vec::new(), ignored)
    }

    fn open_splits(root: &Path, enrol: &str, ask: &str) -> Result<Self> {
        let split_dir = |name: &str, flag: &str| -> Result<PathBuf> {
            let dir = root.join(name);
            if !dir.is_dir() {
                let found: Vec<String> = sorted_entries(root)?
                    .into_iter()
                    .filter(|e| e.is_dir)
                    .map(|e| e.name)
                    .collect();
                bail!(
                    "{}: no `{name}/` split (splits found: {}); pick another with --{flag}",
                    root.display(),
                    found.join(", "),
                );
            }
            Ok(dir)
        };
        if enrol == ask {
            bail!("--enrol {enrol} is also the split asked about; naming and asking the same images measures nothing");
        }
        let (mut enrol_classes, ignored_enrol) = read_classes(&split_dir(enrol, "enrol")?)?;
        let (ask_classes, ignored_ask) = read_classes(&split_dir(ask, "ask")?)?;
        let layout = Layout::Splits {
            enrol: enrol.to_owned(),
            ask: ask.to_owned(),
        };
        let mut classes = Vec::new();
        let mut without = Vec::new();
        for (name, images) in ask_classes {
            match enrol_classes.remove(&name) {
                Some(enrol) => classes.push(Class {
                    name,
                    enrol,
                    ask: images,
                }),
                None => without.push(name),
            }
        }
        // Classes that can be named but have nothing asked still take part: they compete for answers.
        classes.extend(enrol_classes.into_iter().map(|(name, enrol)| Class {
            name,
            enrol,
            ask: Vec::new(),
        }));
        classes.sort_by(|a, b| a.name.cmp(&b.name));
        Self::finish(root, layout, classes, without, ignored_enrol + ignored_ask)
    }

    fn finish(
        root: &Path,
        layout: Layout,
        classes: Vec<Class>,
        classes_without_enrolment: Vec<String>,
        ignored_files: usize,
    ) -> Result<Self> {
        if classes.is_empty() {
            bail!("{}: no class has an image to name", root.display());
        }
        if !classes_without_enrolment.is_empty() {
            tracing::warn!(
                classes = %classes_without_enrolment.join(", "),
                "classes with asked images but none to name them from are left out"
            );
        }
        Ok(Dataset {
            root: root.to_owned(),
            layout,
            classes,
            left_out: LeftOut {
                classes_without_enrolment,
                ignored_files,
            },
        })
    }

    /// A short name for reports and output files: the folder's last component.
    pub fn name(&self) -> String {
        let root = self
            .root
            .canonicalize()
            .unwrap_or_else(|_| self.root.clone());
        root.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "data".to_owned())
    }
}

/// One readable image of an evaluation with its class and view angle.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    /// The image file.
    pub path: PathBuf,
    /// Index into the class list.
    pub class: usize,
    /// View angle in degrees when the file name carries one (see [`angle_of`]).
    pub angle: Option<f32>,
}

impl Item {
    /// The item for `path` of class `class`.
    pub fn new(path: &Path, class: usize) -> Self {
        Item {
            path: path.to_owned(),
            class,
            angle: angle_of(path),
        }
    }
}

/// The view angle a file name carries, in degrees, when the number is below 360: COIL-100's `obj7__35.png`
/// (after a double underscore), ALOI's `7_r35.png` (after `_r`), or a name that is only a number (`035.png`).
/// Other names (`Milk_030.jpg`, a running number after one underscore) carry none.
pub fn angle_of(path: &Path) -> Option<f32> {
    let stem = path.file_stem()?.to_str()?;
    let digits = if let Some((_, tail)) = stem.rsplit_once("__") {
        tail
    } else if let Some((_, tail)) = stem.rsplit_once("_r") {
        tail
    } else {
        stem
    };
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let angle: u32 = digits.parse().ok()?;
    (angle < 360).then_some(angle as f32)
}

/// Smallest angle between two views on a circle, in degrees (0–180).
pub fn angular_distance(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

struct Entry {
    name: String,
    path: PathBuf,
    is_dir: bool,
}

/// Entries of a folder sorted by name, hidden ones (starting with '.') left out.
fn sorted_entries(dir: &Path) -> Result<Vec<Entry>> {
    let read =
        std::fs::read_dir(dir).with_context(|| format!("cannot read folder {}", dir.display()))?;
    let mut entries = Vec::new();
    for entry in read {
        let entry = entry.with_context(|| format!("cannot read folder {}", dir.display()))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let path = entry.path();
        // Follows symbolic links, so a folder of links to images works like a folder of images.
        let is_dir = path.is_dir();
        entries.push(Entry { name, path, is_dir });
    }
    entries.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(entries)
}

/// Class folder → its images in name order; plus the number of non-image files left out.
fn read_classes(dir: &Path) -> Result<(BTreeMap<String, Vec<PathBuf>>, usize)> {
    let mut classes = BTreeMap::new();
    let mut ignored = 0;
    for class in sorted_entries(dir)?.into_iter().filter(|e| e.is_dir) {
        let mut images = Vec::new();
        for entry in sorted_entries(&class.path)? {
            if !entry.is_dir && shared::image_files::is_image_file(&entry.path) {
                images.push(entry.path);
            } else {
                ignored += 1;
            }
        }
        if !images.is_empty() {
            classes.insert(class.name, images);
        }
    }
    Ok((classes, ignored))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(path: &Path) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, b"x").unwrap();
    }

    /// A temporary folder holding `files` (paths inside it).
    fn folder(files: &[&str]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for f in files {
            touch(&dir.path().join(f));
        }
        dir
    }

    #[test]
    fn angles_come_from_coil_names_only() {
        assert_eq!(angle_of(Path::new("obj1__35.png")), Some(35.0));
        assert_eq!(angle_of(Path::new("a/obj002/350.png")), Some(350.0));
        assert_eq!(angle_of(Path::new("Milk_030.jpg")), None);
        assert_eq!(angle_of(Path::new("obj1__400.png")), None);
        assert_eq!(angle_of(Path::new("obj1__.png")), None);
        assert_eq!(angle_of(Path::new("aloi/12/12_r355.png")), Some(355.0));
        assert_eq!(angle_of(Path::new("12_r360.png")), None);
        assert_eq!(angle_of(Path::new("jar_red.png")), None);
        assert_eq!(angular_distance(350.0, 0.0), 10.0);
        assert_eq!(angular_distance(0.0, 180.0), 180.0);
        assert_eq!(angular_distance(90.0, 300.0), 150.0);
    }

    #[test]
    fn class_folders_name_the_first_image() {
        let dir = folder(&[
            "b/020.png",
            "b/000.png",
            "b/010.png",
            "a/x.jpg",
            "a/y.JPG",
            "a/notes.txt",
            "c/obj1__0.ppm",
            "c/obj1__5.bmp",
            "c/obj1__10.tif",
            "c/obj1__15.webp",
            "README.md",
        ]);
        let d = Dataset::open(dir.path(), None, "test").unwrap();
        assert_eq!(d.layout, Layout::Classes);
        let names: Vec<&str> = d.classes.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["a", "b", "c"]);
        assert!(d.classes[0].enrol[0].ends_with("a/x.jpg"));
        assert!(d.classes[1].enrol[0].ends_with("b/000.png"));
        assert_eq!(d.classes[1].ask.len(), 3);
        assert!(d.classes[2].enrol[0].ends_with("c/obj1__0.ppm"));
        assert_eq!(
            d.classes[2].ask.len(),
            4,
            "ppm, bmp, tif and webp are images too"
        );
        assert_eq!(d.left_out.ignored_files, 1);
        assert!(Dataset::open(dir.path(), Some("train"), "test").is_err());
    }

    #[test]
    fn split_folders_name_from_train_or_the_chosen_split() {
        let dir = folder(&[
            "train/cup/2.jpg",
            "train/cup/1.jpg",
            "train/pen/1.jpg",
            "iconic/cup/i.jpg",
            "test/cup/t1.jpg",
            "test/cup/t2.jpg",
            "test/pen/t1.jpg",
            "test/box/t1.jpg",
        ]);
        let d = Dataset::open(dir.path(), None, "test").unwrap();
        assert!(matches!(d.layout, Layout::Splits { .. }));
        let names: Vec<&str> = d.classes.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["cup", "pen"]);
        assert!(d.classes[0].enrol[0].ends_with("train/cup/1.jpg"));
        assert_eq!(d.classes[0].ask.len(), 2);
        assert_eq!(d.left_out.classes_without_enrolment, ["box"]);
        let d = Dataset::open(dir.path(), Some("iconic"), "test").unwrap();
        assert_eq!(d.classes.len(), 1);
        assert_eq!(d.left_out.classes_without_enrolment, ["box", "pen"]);
        let err = Dataset::open(dir.path(), Some("nope"), "test").unwrap_err();
        assert!(err.to_string().contains("iconic, test, train"), "{err}");
        assert!(Dataset::open(dir.path(), Some("test"), "test").is_err());
    }

    #[test]
    fn empty_and_mixed_folders_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let err = Dataset::open(dir.path(), None, "test").unwrap_err();
        assert!(err.to_string().contains("no class folders"), "{err}");
        std::fs::create_dir(dir.path().join("empty")).unwrap();
        let err = Dataset::open(dir.path(), None, "test").unwrap_err();
        assert!(err.to_string().contains("no images"), "{err}");
        touch(&dir.path().join("cup/1.png"));
        touch(&dir.path().join("train/cup/1.png"));
        let err = Dataset::open(dir.path(), None, "test").unwrap_err();
        assert!(err.to_string().contains("one layout"), "{err}");
        assert!(Dataset::open(&dir.path().join("missing"), None, "test").is_err());
    }
}
