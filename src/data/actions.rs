//! The action vocabulary: canonical labels and the mapping from clip and file names.
//!
//! Canonical labels (index = position): `idle, walk, run, jump, eat, attack, hit, death, look,
//! sit, lie, swim, fly`. A clip name maps by the first rule of [`DEFAULT_RULES`] whose pattern
//! occurs in its lowercased name with `_`, `-` and spaces removed (`Gallop_Jump` → `gallopjump`
//! → "jump", tried before "gallop"). A mapping file overrides and extends the rules: one
//! `pattern = label` per line, `#` comments; its rules are tried first. Unknown clips map to
//! `None` and are reported by the caller, never dropped silently.

use std::path::Path;

/// The canonical action labels.
pub const ACTIONS: [&str; 13] = [
    "idle", "walk", "run", "jump", "eat", "attack", "hit", "death", "look", "sit", "lie", "swim",
    "fly",
];

/// The labels whose clips loop (a gait, a stance, grazing): a motion longer than the model's
/// window chains windows for them. The others (jump, attack, hit, death, look, sit, lie) are one
/// movement that ends in a pose: past one window it is held, since a window drawn from a fallen
/// or landed pose under the same label is no part of any clip (a death chained on from lying
/// down rose into a column and mangled the body).
pub const CYCLIC: [&str; 6] = ["idle", "walk", "run", "eat", "swim", "fly"];

/// Whether `label` names a looping action ([`CYCLIC`]); labels outside the canonical set count
/// as one-shot.
pub fn is_cyclic(label: &str) -> bool {
    CYCLIC.contains(&label)
}

/// The gaits: looping actions that keep their pace from one window to the next. In the
/// training species' clips (`dataset build` of the [motion] protocol) two consecutive windows of
/// a walk or a run move at the same mean speed to within ×1.06 (median; ×1.13 at the 80th
/// percentile), while idling and grazing change it by ×1.6 (median): so a rollout matches the
/// pace of its later windows to the window before for these only
/// ([`crate::denoiser::diffusion::draw_at_pace`]).
pub const GAITS: [&str; 4] = ["walk", "run", "swim", "fly"];

/// Whether `label` names a gait ([`GAITS`]).
pub fn is_gait(label: &str) -> bool {
    GAITS.contains(&label)
}

/// `(substring, label)`, tried in order. Quaternius: Walk, Gallop, Gallop_Jump, Jump_toIdle,
/// Idle, Idle_2, Idle_Headlow, Eating, Attack_Headbutt, Attack_Kick, Death, HitReact;
/// Khronos Fox: Survey, Walk, Run; DT4D: Walk, Run, Jump, Attack, Agression, Eat, Death, Hit...;
/// Mesh2Motion: Kick, Head_But, Sneak, Sleep, Fall, lay_to_idle (Bark, Howl, Fetch, Rear,
/// Turn_Left/Right stay unlabelled: no action of the set moves like them).
pub const DEFAULT_RULES: [(&str, &str); 30] = [
    ("jump", "jump"),
    ("leap", "jump"),
    ("hitreact", "hit"),
    ("hit", "hit"),
    ("liedown", "lie"),
    ("death", "death"),
    ("die", "death"),
    ("dying", "death"),
    ("fall", "death"),
    ("attack", "attack"),
    ("kick", "attack"),
    ("headbut", "attack"),
    ("agression", "attack"),
    ("aggression", "attack"),
    ("bite", "attack"),
    ("eat", "eat"),
    ("graze", "eat"),
    ("gallop", "run"),
    ("run", "run"),
    ("trot", "run"),
    ("walk", "walk"),
    ("sneak", "walk"),
    ("sleep", "lie"),
    ("layto", "lie"),
    ("survey", "look"),
    ("look", "look"),
    ("idle", "idle"),
    ("sit", "sit"),
    ("swim", "swim"),
    ("fly", "fly"),
];

/// Errors in a mapping file.
#[derive(Debug, thiserror::Error)]
pub enum VocabularyError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(
        "{path}:{line}: expected `pattern = label` with label one of {labels}, found {found:?}"
    )]
    Syntax {
        path: String,
        line: usize,
        found: String,
        labels: String,
    },
}

/// The label set and the name rules.
#[derive(Clone, Debug)]
pub struct Vocabulary {
    pub labels: Vec<String>,
    pub rules: Vec<(String, String)>,
}

impl Default for Vocabulary {
    fn default() -> Self {
        Self {
            labels: ACTIONS.iter().map(|s| s.to_string()).collect(),
            rules: DEFAULT_RULES
                .iter()
                .map(|(a, b)| (a.to_string(), b.to_string()))
                .collect(),
        }
    }
}

fn squash(s: &str) -> String {
    s.to_lowercase()
        .chars()
        .filter(|c| !matches!(c, '_' | '-' | ' ' | '.'))
        .collect()
}

impl Vocabulary {
    /// The default vocabulary with a mapping file's rules put first.
    pub fn with_file(path: &Path) -> Result<Vocabulary, VocabularyError> {
        let text = std::fs::read_to_string(path).map_err(|source| VocabularyError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let mut v = Vocabulary::default();
        let mut extra = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let l = line.split('#').next().unwrap_or("").trim();
            if l.is_empty() {
                continue;
            }
            let bad = || VocabularyError::Syntax {
                path: path.display().to_string(),
                line: i + 1,
                found: line.to_string(),
                labels: v.labels.join(", "),
            };
            let (pat, label) = l.split_once('=').ok_or_else(bad)?;
            let (pat, label) = (squash(pat.trim()), label.trim().to_lowercase());
            if pat.is_empty() || !v.labels.contains(&label) {
                return Err(bad());
            }
            extra.push((pat, label));
        }
        extra.extend(v.rules);
        v.rules = extra;
        Ok(v)
    }

    /// The canonical label of a clip name, or `None` when no rule matches.
    pub fn label(&self, clip: &str) -> Option<&str> {
        let s = squash(clip);
        self.rules
            .iter()
            .find(|(p, _)| s.contains(p.as_str()))
            .map(|(_, l)| l.as_str())
    }

    /// The index of a label.
    pub fn index(&self, label: &str) -> Option<usize> {
        self.labels.iter().position(|l| l == label)
    }
}
