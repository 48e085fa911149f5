//! The people publication (`follow/<robot>/people`, docs/operator.md):
//! the left view's detections of one processed frame as a
//! [`PeopleFrame`]. Pure: people, similarities and template in, message out.

use std::collections::VecDeque;

use sf_shared::people::{PeopleFrame, PersonView, MAX_PEOPLE};

use crate::ident::descriptor::Descriptor;
use crate::ident::template::Template;
use crate::pose::layout::LimbPair;
use crate::pose::Person;

/// What one frame's publication is made of.
#[derive(Debug)]
pub struct PeopleScene<'a> {
    /// The robot.
    pub robot_id: &'a str,
    /// The frame's run id.
    pub run_id: u64,
    /// The frame's sequence.
    pub frame_sequence: u64,
    /// Its capture time, ns.
    pub capture_ns: u64,
    /// Left image `[width, height]`, pixels.
    pub image_size_px: [u32; 2],
    /// The left view's people.
    pub people: &'a [Person],
    /// Similarity per person (`None` where not described, or no template).
    pub similarities: &'a [Option<f64>],
    /// The tracker's choice among `people`.
    pub target: Option<usize>,
    /// The body layout's limbs.
    pub limbs: &'a [LimbPair],
    /// The robot's template, if enrolled.
    pub template: Option<&'a Template>,
}

/// The message for one frame; at most [`MAX_PEOPLE`] people (the decoder's
/// order, so indices stay those `EnrollTarget` takes).
pub fn people_frame(scene: &PeopleScene<'_>) -> PeopleFrame {
    let finite = |v: f64| v.is_finite().then_some(v);
    let people = scene
        .people
        .iter()
        .take(MAX_PEOPLE)
        .enumerate()
        .map(|(i, person)| PersonView {
            index: u32::try_from(i).unwrap_or(u32::MAX),
            bbox_px: person.bbox().unwrap_or([0.0; 4]),
            keypoints: person
                .keypoints
                .iter()
                .map(|k| k.map(|k| [k.x, k.y, k.score]))
                .collect(),
            similarity: scene
                .similarities
                .get(i)
                .copied()
                .flatten()
                .and_then(finite),
        })
        .collect::<Vec<_>>();
    PeopleFrame {
        robot_id: scene.robot_id.to_string(),
        run_id: scene.run_id,
        frame_sequence: scene.frame_sequence,
        capture_ns: scene.capture_ns,
        image_width_px: scene.image_size_px[0],
        image_height_px: scene.image_size_px[1],
        target_index: scene
            .target
            .filter(|&i| i < people.len())
            .and_then(|i| u32::try_from(i).ok()),
        people,
        limbs: scene
            .limbs
            .iter()
            .filter_map(|l| Some([u8::try_from(l.a).ok()?, u8::try_from(l.b).ok()?]))
            .collect(),
        template_rgb: scene.template.map(|t| swatch_rgb(&t.current)),
    }
}

/// Frames whose people a robot's server last published, kept for
/// `EnrollTargetInFrame`: a console names the frame it showed, and the
/// server enrols from that frame's left view even when newer ones came since.
pub const SHOWN_FRAMES: usize = 8;

/// One frame the people were published for: its identity and its left JPEG
/// as the robot sent it (tens of kB; decoded only when enrolled from).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShownFrame {
    /// `StereoFrame::run_id`.
    pub run_id: u64,
    /// `StereoFrame::sequence`.
    pub sequence: u64,
    /// The left view's JPEG.
    pub left_jpeg: Vec<u8>,
}

/// The last [`SHOWN_FRAMES`] frames people were published for, oldest
/// first: a fixed bound, whatever arrives.
#[derive(Debug, Default)]
pub struct ShownFrames {
    frames: VecDeque<ShownFrame>,
}

impl ShownFrames {
    /// Keeps `frame`, forgetting the oldest past [`SHOWN_FRAMES`].
    pub fn push(&mut self, frame: ShownFrame) {
        if self.frames.len() >= SHOWN_FRAMES {
            self.frames.pop_front();
        }
        self.frames.push_back(frame);
    }

    /// The frame `run_id`/`sequence`, if still held.
    pub fn get(&self, run_id: u64, sequence: u64) -> Option<&ShownFrame> {
        self.frames
            .iter()
            .rev()
            .find(|f| f.run_id == run_id && f.sequence == sequence)
    }

    /// The newest frame held.
    pub fn latest(&self) -> Option<&ShownFrame> {
        self.frames.back()
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

/// The colour an operator recognises the target by: the weighted circular
/// mean hue and mean saturation of the torso histogram, at a fixed bright
/// value (the histogram has no brightness). Grey when it holds no colour.
pub fn swatch_rgb(descriptor: &Descriptor) -> [u8; 3] {
    let hue_bins = descriptor.spec.hue_bins.max(1) as usize;
    let sat_bins = descriptor.spec.sat_bins.max(1) as usize;
    let min_sat = f64::from(descriptor.spec.min_saturation);
    let (mut sx, mut sy, mut sat, mut total) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (i, &w) in descriptor.upper.iter().enumerate() {
        let w = f64::from(w);
        if w.is_nan() || w <= 0.0 {
            continue;
        }
        let (h, s) = (i / sat_bins, i % sat_bins);
        // OpenCV hue 0..180 is 0..360 degrees.
        let angle = (h as f64 + 0.5) / hue_bins as f64 * std::f64::consts::TAU;
        sx += w * angle.cos();
        sy += w * angle.sin();
        let level = min_sat + (s as f64 + 0.5) / sat_bins as f64 * (256.0 - min_sat);
        sat += w * level;
        total += w;
    }
    if total <= 0.0 {
        return [160, 160, 160];
    }
    let hue_deg = sy.atan2(sx).to_degrees().rem_euclid(360.0);
    hsv_to_rgb(hue_deg, (sat / total / 255.0).clamp(0.0, 1.0), 0.85)
}

fn hsv_to_rgb(hue_deg: f64, s: f64, v: f64) -> [u8; 3] {
    let c = v * s;
    let x = c * (1.0 - ((hue_deg / 60.0) % 2.0 - 1.0).abs());
    let m = v - c;
    let (r, g, b) = match (hue_deg / 60.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let byte = |f: f64| ((f + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    [byte(r), byte(g), byte(b)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ident::config::IdentConfig;
    use crate::ident::descriptor::DescriptorSpec;
    use crate::pose::Keypoint;

    fn descriptor_at(hue_bin: usize, sat_bin: usize) -> Descriptor {
        let spec = DescriptorSpec::of(&IdentConfig::default());
        let mut upper = vec![0.0; spec.len()];
        upper[hue_bin * spec.sat_bins as usize + sat_bin] = 1.0;
        Descriptor {
            spec,
            upper,
            lower: None,
            upper_coloured_fraction: 1.0,
            upper_region_px: 100,
            region_estimated: false,
        }
    }

    #[test]
    fn swatch_takes_the_histogram_hue() {
        let spec = DescriptorSpec::of(&IdentConfig::default());
        let last_sat = spec.sat_bins as usize - 1;
        // Hue bin 0 is red, a third of the way round is green, two thirds blue.
        let red = swatch_rgb(&descriptor_at(0, last_sat));
        assert!(red[0] > 150 && red[1] < 80 && red[2] < 80, "{red:?}");
        let third = spec.hue_bins as usize / 3;
        let green = swatch_rgb(&descriptor_at(third, last_sat));
        assert!(
            green[1] > 150 && green[0] < 120 && green[2] < 120,
            "{green:?}"
        );
        let blue = swatch_rgb(&descriptor_at(2 * third, last_sat));
        assert!(blue[2] > 150 && blue[0] < 120 && blue[1] < 120, "{blue:?}");
        let mut empty = descriptor_at(0, 0);
        empty.upper.iter_mut().for_each(|v| *v = 0.0);
        assert_eq!(swatch_rgb(&empty), [160, 160, 160]);
    }

    #[test]
    fn frame_numbers_people_in_order_and_marks_the_target() {
        let kp = |x: f32, y: f32| Some(Keypoint { x, y, score: 0.9 });
        let people = vec![
            Person {
                keypoints: vec![kp(10.0, 10.0), kp(20.0, 50.0), None],
                score: 1.0,
            },
            Person {
                keypoints: vec![kp(100.0, 10.0), None, kp(110.0, 60.0)],
                score: 1.0,
            },
        ];
        let limbs = [LimbPair {
            a: 0,
            b: 1,
            paf_x: 0,
            paf_y: 1,
        }];
        let frame = people_frame(&PeopleScene {
            robot_id: "r1",
            run_id: 3,
            frame_sequence: 9,
            capture_ns: 5,
            image_size_px: [640, 480],
            people: &people,
            similarities: &[Some(0.2), Some(f64::NAN)],
            target: Some(1),
            limbs: &limbs,
            template: None,
        });
        assert_eq!(frame.people.len(), 2);
        assert_eq!(frame.people[1].index, 1);
        assert_eq!(frame.people[1].bbox_px, [100.0, 10.0, 10.0, 50.0]);
        assert_eq!(frame.people[0].keypoints[2], None);
        assert_eq!(frame.people[0].similarity, Some(0.2));
        assert_eq!(frame.people[1].similarity, None, "NaN is not a similarity");
        assert_eq!(frame.target_index, Some(1));
        assert_eq!(frame.limbs, vec![[0, 1]]);
        assert_eq!(frame.template_rgb, None);
        assert_eq!((frame.run_id, frame.frame_sequence), (3, 9));
        let out_of_range = people_frame(&PeopleScene {
            target: Some(5),
            ..PeopleScene {
                robot_id: "r1",
                run_id: 3,
                frame_sequence: 9,
                capture_ns: 5,
                image_size_px: [640, 480],
                people: &people,
                similarities: &[],
                target: None,
                limbs: &limbs,
                template: None,
            }
        });
        assert_eq!(out_of_range.target_index, None);
    }

    #[test]
    fn the_shown_frames_are_the_last_few_only() {
        let mut shown = ShownFrames::default();
        assert!(shown.is_empty() && shown.latest().is_none());
        for sequence in 0..20 {
            shown.push(ShownFrame {
                run_id: 4,
                sequence,
                left_jpeg: vec![sequence as u8],
            });
        }
        assert_eq!(shown.len(), SHOWN_FRAMES);
        assert_eq!(shown.latest().map(|f| f.sequence), Some(19));
        assert!(shown.get(4, 20 - SHOWN_FRAMES as u64 - 1).is_none());
        assert_eq!(
            shown
                .get(4, 20 - SHOWN_FRAMES as u64)
                .map(|f| f.left_jpeg.clone()),
            Some(vec![12])
        );
        assert!(shown.get(5, 19).is_none(), "another run's frame");
    }
}
