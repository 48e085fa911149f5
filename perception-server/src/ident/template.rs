//! The target template: a versioned JSON file with the descriptor, the
//! settings and thresholds it is used with, and when and from what it was
//! made; enrolment from a frame; slow, guarded adaptation.
//!
//! The template carries its whole [`IdentConfig`]: people must be described
//! with the settings the template was made with, and the thresholds travel
//! with it, so a template enrolled on one machine decides the same way on
//! another. File format (`format` and `version` are checked on load):
//!
//! ```json
//! { "format": "stereo-follow/ident-template", "version": 1,
//!   "created_unix_s": 1765915200, "created_utc": "2025-12-16T20:00:00Z",
//!   "source": { "origin": "test-data/bus.jpg", "person_index": 0,
//!               "chosen_by": "largest_central", "bbox": [x, y, w, h],
//!               "image_size": [810, 1080] },
//!   "config": { ...IdentConfig... }, "enrolled": { ...Descriptor... },
//!   "current": { ...Descriptor... }, "updates": 0 }
//! ```

use std::path::Path;

use opencv::core::Mat;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};
use sf_shared::config::Validate;

use super::config::IdentConfig;
use super::decision::Decision;
use super::descriptor::{descriptor_similarity, Descriptor, DescriptorSpec, FrameColour};
use super::region::PartIndices;
use super::IdentError;
use crate::pose::Person;

/// The `format` field of every template file.
pub const TEMPLATE_FORMAT: &str = "stereo-follow/ident-template";
/// The template file version this build reads and writes.
pub const TEMPLATE_VERSION: u32 = 1;

/// How the enrolled person was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PersonChoice {
    /// The largest, most central describable person.
    LargestCentral,
    /// The person with this index, as `detect` numbers them.
    Index(usize),
}

/// What a template was made from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TemplateSource {
    /// The image file, or a description of the live frame
    /// (e.g. `robot r1 left camera, frame 1234`).
    pub origin: String,
    /// Index of the person among the people detected.
    pub person_index: usize,
    /// How that person was chosen.
    pub chosen_by: PersonChoice,
    /// `[x, y, w, h]` around the person's keypoints, image pixels.
    pub bbox: [f32; 4],
    /// `[width, height]` of the image, pixels.
    pub image_size: [u32; 2],
}

/// A target template.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Template {
    /// Always [`TEMPLATE_FORMAT`].
    pub format: String,
    /// [`TEMPLATE_VERSION`] of the build that wrote it.
    pub version: u32,
    /// When it was made, seconds since the Unix epoch.
    pub created_unix_s: u64,
    /// The same, as `YYYY-MM-DDTHH:MM:SSZ`.
    pub created_utc: String,
    /// What it was made from.
    pub source: TemplateSource,
    /// Descriptor settings, similarity method and thresholds.
    pub config: IdentConfig,
    /// The descriptor at enrolment (adaptation never drifts far from it).
    pub enrolled: Descriptor,
    /// The descriptor compared against: `enrolled` plus adaptation.
    pub current: Descriptor,
    /// Adaptation updates applied since enrolment.
    pub updates: u64,
}

/// The result of an enrolment.
#[derive(Debug, Clone, PartialEq)]
pub struct Enrolment {
    /// The template.
    pub template: Template,
    /// Which person it was made from.
    pub person_index: usize,
}

impl Template {
    /// A new template from a descriptor made with `config`, made at
    /// `created_unix_ns` (the caller's clock: the wall for a command-line
    /// enrolment, the request's time in the server, the recorded time in a
    /// replay, so that a replay writes the same template).
    pub fn new(
        descriptor: Descriptor,
        config: IdentConfig,
        source: TemplateSource,
        created_unix_ns: u64,
    ) -> Self {
        let created_unix_s = created_unix_ns / 1_000_000_000;
        Self {
            format: TEMPLATE_FORMAT.to_string(),
            version: TEMPLATE_VERSION,
            created_unix_s,
            created_utc: utc_timestamp(created_unix_s),
            source,
            config,
            enrolled: descriptor.clone(),
            current: descriptor,
            updates: 0,
        }
    }

    /// Similarity of a descriptor to the current template.
    pub fn similarity(&self, descriptor: &Descriptor) -> Result<f64, IdentError> {
        descriptor_similarity(
            &self.current,
            descriptor,
            self.config.method,
            self.config.lower_weight,
        )
    }

    /// Slow adaptation: blends the target's descriptor into the template
    /// when the frame's decision picked it confidently (`decision.best`,
    /// not ambiguous) at or above `adapt_min_similarity`, and only if the
    /// result stays at or above the acceptance threshold against the
    /// enrolled descriptor (no drift onto someone else). Returns whether the
    /// template changed.
    pub fn adapt(
        &mut self,
        decision: &Decision,
        candidates: &[Option<Descriptor>],
    ) -> Result<bool, IdentError> {
        let rate = self.config.adaptation_rate;
        if rate <= 0.0 || decision.ambiguous {
            return Ok(false);
        }
        let Some(best) = decision.best else {
            return Ok(false);
        };
        let (Some(Some(similarity)), Some(Some(seen))) =
            (decision.similarities.get(best), candidates.get(best))
        else {
            return Ok(false);
        };
        if *similarity < f64::from(self.config.adapt_min_similarity) {
            return Ok(false);
        }
        if seen.spec != self.current.spec {
            return Err(IdentError::Incompatible {
                template: self.current.spec,
                descriptor: seen.spec,
            });
        }
        let mut next = self.current.clone();
        blend(&mut next.upper, &seen.upper, rate);
        match (&mut next.lower, &seen.lower) {
            (Some(mine), Some(theirs)) => blend(mine, theirs, rate),
            (None, Some(theirs)) => next.lower = Some(theirs.clone()),
            _ => {}
        }
        let to_enrolled = descriptor_similarity(
            &self.enrolled,
            &next,
            self.config.method,
            self.config.lower_weight,
        )?;
        if to_enrolled < f64::from(self.config.accept_threshold) {
            return Ok(false);
        }
        self.current = next;
        self.updates += 1;
        Ok(true)
    }

    /// Parses and checks a template from JSON text; `origin` names it in errors.
    pub fn from_json(text: &str, origin: &Path) -> Result<Self, IdentError> {
        let bad = |message: String| IdentError::BadTemplate {
            path: origin.to_path_buf(),
            message,
        };
        // Format and version first, so an old or foreign file says so
        // rather than failing on some field.
        #[derive(Deserialize)]
        struct Header {
            format: Option<String>,
            version: Option<u32>,
        }
        let header: Header =
            serde_json::from_str(text).map_err(|err| bad(format!("not a JSON template: {err}")))?;
        if header.format.as_deref() != Some(TEMPLATE_FORMAT) {
            return Err(bad(format!(
                "format is {:?}, expected {TEMPLATE_FORMAT:?}",
                header.format
            )));
        }
        if header.version != Some(TEMPLATE_VERSION) {
            return Err(bad(format!(
                "version {:?} is not supported (this build reads version {TEMPLATE_VERSION})",
                header.version
            )));
        }
        let template: Template =
            serde_json::from_str(text).map_err(|err| bad(format!("invalid template: {err}")))?;
        template
            .config
            .validate("config")
            .map_err(|err| bad(err.to_string()))?;
        let spec = DescriptorSpec::of(&template.config);
        for (name, d) in [
            ("enrolled", &template.enrolled),
            ("current", &template.current),
        ] {
            if d.spec != spec {
                return Err(bad(format!("{name}.spec does not match the config")));
            }
            let lengths_ok = d.upper.len() == spec.len()
                && d.lower.as_ref().is_none_or(|l| l.len() == spec.len());
            if !lengths_ok {
                return Err(bad(format!(
                    "{name} histograms must have {} values",
                    spec.len()
                )));
            }
            if d.upper
                .iter()
                .chain(d.lower.iter().flatten())
                .any(|v| !v.is_finite() || *v < 0.0)
            {
                return Err(bad(format!(
                    "{name} histograms must be finite and non-negative"
                )));
            }
        }
        Ok(template)
    }

    /// Reads a template file.
    pub fn load(path: &Path) -> Result<Self, IdentError> {
        let text = std::fs::read_to_string(path).map_err(|cause| IdentError::Io {
            path: path.to_path_buf(),
            cause,
        })?;
        Self::from_json(&text, path)
    }

    /// The template as pretty JSON.
    pub fn to_json(&self) -> String {
        // Plain data with string keys: serialisation cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Writes the template (to a temporary file first, then renamed, so a
    /// reader never sees half a template).
    pub fn save(&self, path: &Path) -> Result<(), IdentError> {
        let io = |cause| IdentError::Io {
            path: path.to_path_buf(),
            cause,
        };
        let mut temporary = path.as_os_str().to_owned();
        temporary.push(".tmp");
        let temporary = std::path::PathBuf::from(temporary);
        std::fs::write(&temporary, self.to_json() + "\n").map_err(io)?;
        std::fs::rename(&temporary, path).map_err(io)
    }
}

/// `into = (1 - rate) * into + rate * from`, re-normalised to sum 1.
fn blend(into: &mut [f32], from: &[f32], rate: f32) {
    for (a, b) in into.iter_mut().zip(from) {
        *a = (1.0 - rate) * *a + rate * b;
    }
    let total: f32 = into.iter().sum();
    if total > 0.0 {
        into.iter_mut().for_each(|v| *v /= total);
    }
}

/// The person to enrol: by index, or the largest, most central one whose
/// torso can be described (`describable[i]`). Size is the keypoint
/// bounding-box area; centrality scales it from 1 (centre) down to 0.5
/// (image edge).
pub fn choose_person(
    people: &[Person],
    describable: &[bool],
    image_width: f32,
    choice: PersonChoice,
) -> Result<usize, IdentError> {
    match choice {
        PersonChoice::Index(index) => {
            if index < people.len() {
                Ok(index)
            } else {
                Err(IdentError::PersonIndexOutOfRange {
                    index,
                    count: people.len(),
                })
            }
        }
        PersonChoice::LargestCentral => {
            let half_width = (image_width / 2.0).max(1.0);
            people
                .iter()
                .enumerate()
                .filter(|(i, _)| describable.get(*i).copied().unwrap_or(false))
                .filter_map(|(i, p)| {
                    let [x, _, w, h] = p.bbox()?;
                    let offset = ((x + w / 2.0 - half_width) / half_width).abs().min(1.0);
                    Some((i, w.max(1.0) * h.max(1.0) * (1.0 - 0.5 * offset)))
                })
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _)| i)
                .ok_or(IdentError::NoPerson)
        }
    }
}

/// Enrols a template from one frame: describes the people, picks one
/// (`choice`) and makes the template. `origin` says where the frame came
/// from (a file name, or robot, camera and frame number for live enrolment).
/// The person chosen by index must be describable: its error says why not
/// (e.g. [`IdentError::NoColourInformation`]). The template is stamped
/// `created_unix_ns` (see [`Template::new`]).
pub fn enroll(
    image_bgr: &Mat,
    people: &[Person],
    parts: &PartIndices,
    choice: PersonChoice,
    config: &IdentConfig,
    origin: &str,
    created_unix_ns: u64,
) -> Result<Enrolment, IdentError> {
    let frame = FrameColour::new(image_bgr, config)?;
    let (person_index, descriptor) = match choice {
        PersonChoice::Index(_) => {
            let index = choose_person(people, &[], image_bgr.cols() as f32, choice)?;
            (index, frame.describe(&people[index], parts)?)
        }
        PersonChoice::LargestCentral => {
            let mut described: Vec<Option<Descriptor>> = Vec::with_capacity(people.len());
            let mut first_error = None;
            for person in people {
                match frame.describe(person, parts) {
                    Ok(d) => described.push(Some(d)),
                    Err(err) if err.is_per_person() => {
                        first_error.get_or_insert(err);
                        described.push(None);
                    }
                    Err(err) => return Err(err),
                }
            }
            let describable: Vec<bool> = described.iter().map(Option::is_some).collect();
            match choose_person(people, &describable, image_bgr.cols() as f32, choice) {
                Ok(index) => match described.swap_remove(index) {
                    Some(d) => (index, d),
                    None => return Err(IdentError::NoPerson),
                },
                // Everybody failed the same way (a grey image): say why.
                Err(IdentError::NoPerson) => {
                    return Err(first_error.unwrap_or(IdentError::NoPerson))
                }
                Err(err) => return Err(err),
            }
        }
    };
    let source = TemplateSource {
        origin: origin.to_string(),
        person_index,
        chosen_by: choice,
        bbox: people[person_index].bbox().unwrap_or([0.0; 4]),
        image_size: [
            image_bgr.cols().max(0) as u32,
            image_bgr.rows().max(0) as u32,
        ],
    };
    Ok(Enrolment {
        template: Template::new(descriptor, config.clone(), source, created_unix_ns),
        person_index,
    })
}

/// `YYYY-MM-DDTHH:MM:SSZ` of a Unix time (proleptic Gregorian, UTC).
pub fn utc_timestamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let seconds = unix_s % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        seconds / 3600,
        seconds / 60 % 60,
        seconds % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ident::config::{DescriptorKind, Normalisation};
    use crate::ident::decision::decide;
    use crate::pose::Keypoint;

    /// 2025-12-16T20:01:01Z, with nanoseconds the stamp drops.
    const CREATED_UNIX_NS: u64 = 1_765_915_261_250_000_000;

    fn spec() -> DescriptorSpec {
        DescriptorSpec::of(&IdentConfig::default())
    }

    fn descriptor(peak_bin: usize) -> Descriptor {
        let spec = spec();
        let mut upper = vec![0.0; spec.len()];
        upper[peak_bin] = 1.0;
        Descriptor {
            spec,
            upper,
            lower: None,
            upper_coloured_fraction: 0.9,
            upper_region_px: 5000,
            region_estimated: false,
        }
    }

    fn source() -> TemplateSource {
        TemplateSource {
            origin: "unit".into(),
            person_index: 0,
            chosen_by: PersonChoice::LargestCentral,
            bbox: [0.0, 0.0, 10.0, 20.0],
            image_size: [640, 480],
        }
    }

    #[test]
    fn utc_timestamps_match_known_dates() {
        assert_eq!(utc_timestamp(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_timestamp(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_timestamp(1_765_915_261), "2025-12-16T20:01:01Z");
    }

    #[test]
    fn a_template_is_stamped_with_the_time_it_is_given() {
        let template = Template::new(
            descriptor(3),
            IdentConfig::default(),
            source(),
            CREATED_UNIX_NS,
        );
        assert_eq!(template.created_unix_s, 1_765_915_261);
        assert_eq!(template.created_utc, "2025-12-16T20:01:01Z");
    }

    #[test]
    fn json_round_trips_and_checks_format_and_version() {
        let template = Template::new(
            descriptor(3),
            IdentConfig::default(),
            source(),
            CREATED_UNIX_NS,
        );
        let text = template.to_json();
        let back = Template::from_json(&text, Path::new("t.json")).expect("round trip");
        assert_eq!(back, template);

        let wrong_version = text.replacen("\"version\": 1", "\"version\": 9", 1);
        let err = Template::from_json(&wrong_version, Path::new("t.json")).expect_err("v9");
        assert!(
            err.to_string().contains("version Some(9) is not supported"),
            "{err}"
        );
        let foreign = text.replacen(TEMPLATE_FORMAT, "something-else", 1);
        let err = Template::from_json(&foreign, Path::new("t.json")).expect_err("format");
        assert!(err.to_string().contains("format"), "{err}");
        let err = Template::from_json("{", Path::new("t.json")).expect_err("junk");
        assert!(err.to_string().contains("not a JSON template"), "{err}");
    }

    #[test]
    fn a_histogram_that_does_not_fit_the_config_is_rejected() {
        let mut template = Template::new(
            descriptor(3),
            IdentConfig::default(),
            source(),
            CREATED_UNIX_NS,
        );
        template.current.upper.pop();
        let err = Template::from_json(&template.to_json(), Path::new("t.json")).expect_err("short");
        assert!(err.to_string().contains("histograms must have"), "{err}");
        let mut template = Template::new(
            descriptor(3),
            IdentConfig::default(),
            source(),
            CREATED_UNIX_NS,
        );
        template.config.descriptor = DescriptorKind::Hue;
        let err = Template::from_json(&template.to_json(), Path::new("t.json")).expect_err("spec");
        assert!(err.to_string().contains("spec does not match"), "{err}");
    }

    #[test]
    fn save_and_load_a_file() {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("t.json");
        let template = Template::new(
            descriptor(5),
            IdentConfig::default(),
            source(),
            CREATED_UNIX_NS,
        );
        template.save(&path).expect("save");
        assert_eq!(Template::load(&path).expect("load"), template);
        let missing = Template::load(&dir.path().join("none.json")).expect_err("missing");
        assert!(matches!(missing, IdentError::Io { .. }));
    }

    #[test]
    fn adaptation_learns_only_from_confident_unambiguous_matches() {
        let config = IdentConfig {
            normalisation: Normalisation::None,
            ..IdentConfig::default()
        };
        let mut template = Template::new(descriptor(3), config, source(), CREATED_UNIX_NS);
        let mut seen = descriptor(3);
        seen.upper[3] = 0.9;
        seen.upper[4] = 0.1;
        let candidates = vec![Some(seen.clone()), Some(descriptor(40))];
        let sims: Vec<Option<f64>> = candidates
            .iter()
            .map(|c| c.as_ref().map(|d| template.similarity(d).expect("sim")))
            .collect();
        let decision = decide(&sims, 0.6, 0.08);
        assert_eq!(decision.best, Some(0));
        assert!(template.adapt(&decision, &candidates).expect("adapt"));
        assert_eq!(template.updates, 1);
        assert!(template.current.upper[4] > 0.0);
        assert_eq!(template.enrolled.upper[4], 0.0);

        // Ambiguous: no update.
        let ambiguous = decide(&[Some(0.9), Some(0.88)], 0.6, 0.08);
        let pair = vec![Some(seen.clone()), Some(seen.clone())];
        assert!(!template.adapt(&ambiguous, &pair).expect("ambiguous"));
        // Below adapt_min_similarity: no update.
        let weak = decide(&[Some(0.65)], 0.6, 0.08);
        assert!(!template.adapt(&weak, &candidates[..1]).expect("weak"));
        assert_eq!(template.updates, 1);
    }

    #[test]
    fn adaptation_never_drifts_away_from_the_enrolled_descriptor() {
        let config = IdentConfig {
            adaptation_rate: 1.0,
            ..IdentConfig::default()
        };
        let mut template = Template::new(descriptor(3), config, source(), CREATED_UNIX_NS);
        // A confident decision (as if the scores said so) on a different colour.
        let decision = decide(&[Some(0.95)], 0.6, 0.08);
        assert!(!template
            .adapt(&decision, &[Some(descriptor(50))])
            .expect("adapt"));
        assert_eq!(template.current, template.enrolled);
    }

    fn person_at(x: f32, width: f32) -> Person {
        let mut keypoints = vec![None; 18];
        keypoints[1] = Some(Keypoint {
            x,
            y: 10.0,
            score: 1.0,
        });
        keypoints[8] = Some(Keypoint {
            x: x + width,
            y: 10.0 + 2.0 * width,
            score: 1.0,
        });
        Person {
            keypoints,
            score: 1.0,
        }
    }

    #[test]
    fn the_largest_central_describable_person_is_chosen() {
        // Same size: the central one wins; a much larger one at the edge still wins.
        let people = vec![
            person_at(0.0, 50.0),
            person_at(300.0, 50.0),
            person_at(560.0, 80.0),
        ];
        let all = [true, true, true];
        assert_eq!(
            choose_person(&people, &all, 640.0, PersonChoice::LargestCentral).expect("c"),
            2
        );
        let people = vec![person_at(0.0, 50.0), person_at(300.0, 50.0)];
        assert_eq!(
            choose_person(&people, &all, 640.0, PersonChoice::LargestCentral).expect("c"),
            1
        );
        assert_eq!(
            choose_person(&people, &[true, false], 640.0, PersonChoice::LargestCentral).expect("c"),
            0
        );
        assert!(matches!(
            choose_person(
                &people,
                &[false, false],
                640.0,
                PersonChoice::LargestCentral
            ),
            Err(IdentError::NoPerson)
        ));
        assert!(matches!(
            choose_person(&people, &all, 640.0, PersonChoice::Index(2)),
            Err(IdentError::PersonIndexOutOfRange { index: 2, count: 2 })
        ));
    }
}
