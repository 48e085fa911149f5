//! Identification on real images with the real pose model: a template
//! enrolled from one person picks that person again and rejects the others,
//! through lighting changes and colour casts; a grey image has no colour
//! information; look-alikes are ambiguous, never a confident wrong match.
//!
//! The pose network runs once per image on the original pixels; lighting
//! changes are applied to the pixels and the same keypoints are reused, so
//! these tests exercise identification, not detection. Without the model
//! (`bash deploy/setup.sh`) every test prints a SKIP line and returns.

mod common;

use opencv::core::Mat;
use perception_server::ident::lighting::Change;
use perception_server::ident::{
    describe_people, enroll, identify, Decision, Descriptor, IdentConfig, IdentError, PartIndices,
    PersonChoice, Template,
};
use perception_server::pose::pipeline::{PoseConfig, PosePipeline};
use perception_server::pose::Person;

/// When the tests' templates are made (any fixed time).
const ENROLLED_UNIX_NS: u64 = 1_765_915_200_000_000_000;

struct Scene {
    image: Mat,
    people: Vec<Person>,
    parts: PartIndices,
}

fn scene(name: &str) -> Scene {
    let image = common::read_bgr(&common::real_image(name));
    let mut pipeline =
        PosePipeline::new(&PoseConfig::default()).unwrap_or_else(|err| panic!("{err}"));
    let people = pipeline.detect(&image).expect("detect").people;
    let parts = PartIndices::from_layout(pipeline.layout()).expect("layout has the torso parts");
    Scene {
        image,
        people,
        parts,
    }
}

/// Every person of `image` (keypoints from the original), `None` where not describable.
fn candidates(scene: &Scene, image: &Mat, config: &IdentConfig) -> Vec<Option<Descriptor>> {
    describe_people(image, &scene.people, &scene.parts, config)
        .expect("describe")
        .into_iter()
        .map(|r| match r {
            Ok(d) => Some(d),
            Err(err) if err.is_per_person() => None,
            Err(err) => panic!("{err}"),
        })
        .collect()
}

/// Templates for every person whose torso has colour in the original image.
fn templates(scene: &Scene, config: &IdentConfig) -> Vec<(usize, Template)> {
    (0..scene.people.len())
        .filter_map(|i| {
            enroll(
                &scene.image,
                &scene.people,
                &scene.parts,
                PersonChoice::Index(i),
                config,
                "test",
                ENROLLED_UNIX_NS,
            )
            .ok()
            .map(|e| (i, e.template))
        })
        .collect()
}

fn show(decision: &Decision) -> String {
    let sims: Vec<String> = decision
        .similarities
        .iter()
        .map(|s| s.map_or("-".into(), |v| format!("{v:.3}")))
        .collect();
    format!(
        "{} best {:?} contenders {:?} [{}]",
        decision.verdict(),
        decision.best,
        decision.contenders,
        sims.join(", ")
    )
}

#[test]
fn a_template_from_bus_picks_that_person_again_and_rejects_the_others() {
    if !common::model_present("a_template_from_bus_picks_that_person_again") {
        return;
    }
    let scene = scene("bus.jpg");
    let config = IdentConfig::default();
    let templates = templates(&scene, &config);
    assert!(
        templates.len() >= 2,
        "expected at least two describable people in bus.jpg, got {}",
        templates.len()
    );
    let people = candidates(&scene, &scene.image, &config);
    for (target, template) in &templates {
        let decision = identify(template, &people).expect("identify");
        assert_eq!(
            decision.best,
            Some(*target),
            "person {target}: {}",
            show(&decision)
        );
        let threshold = f64::from(template.config.accept_threshold);
        for (i, s) in decision.similarities.iter().enumerate() {
            if i != *target {
                assert!(
                    s.is_none_or(|s| s < threshold),
                    "person {i} accepted for template {target}: {}",
                    show(&decision)
                );
            }
        }
    }
}

#[test]
fn the_target_survives_gamma_gain_and_colour_casts_where_the_paper_fails() {
    if !common::model_present("the_target_survives_gamma_gain_and_colour_casts") {
        return;
    }
    for name in ["bus.jpg", "messi5.jpg"] {
        let scene = scene(name);
        let config = IdentConfig::default();
        let templates = templates(&scene, &config);
        assert!(!templates.is_empty(), "{name}: nobody to enrol");
        let mut paper_failures = 0;
        let mut failures = Vec::new();
        for change in Change::lighting_sweep() {
            let changed = change.apply(&scene.image).expect("apply");
            let people = candidates(&scene, &changed, &config);
            let paper_people = candidates(&scene, &changed, &IdentConfig::paper());
            for (target, template) in &templates {
                let decision = identify(template, &people).expect("identify");
                assert!(
                    decision.best.is_none_or(|b| b == *target),
                    "{name}, {}: template of person {target} matched someone else: {}",
                    change.label(),
                    show(&decision)
                );
                if decision.best != Some(*target) {
                    failures.push(format!(
                        "{name}, {}: template of person {target}: {}",
                        change.label(),
                        show(&decision)
                    ));
                }
                if let Ok(paper) = enroll(
                    &scene.image,
                    &scene.people,
                    &scene.parts,
                    PersonChoice::Index(*target),
                    &IdentConfig::paper(),
                    "test",
                    ENROLLED_UNIX_NS,
                ) {
                    let paper_decision = identify(&paper.template, &paper_people).expect("paper");
                    if paper_decision.best != Some(*target) {
                        paper_failures += 1;
                    }
                }
            }
        }
        let trials = templates.len() * Change::lighting_sweep().len();
        eprintln!(
            "{name}: lost the target in {} of {trials} lighting trials (the paper's hue-only method: {paper_failures}):\n{}",
            failures.len(),
            failures.join("\n")
        );
        // Some changes destroy the colour (gain 2x clips a beige coat to
        // white; gamma 2.5 crushes a dark coat seen edge-on): those may be
        // missed, but at most one trial in ten, and fewer than the paper.
        assert!(
            failures.len() * 10 <= trials,
            "{name}: lost in {} of {trials} trials",
            failures.len()
        );
        assert!(
            failures.len() < paper_failures.max(1),
            "{name}: not better than the paper ({} vs {paper_failures})",
            failures.len()
        );
    }
}

#[test]
fn a_grey_image_has_no_colour_information() {
    if !common::model_present("a_grey_image_has_no_colour_information") {
        return;
    }
    let grey = scene("basketball1.png");
    assert!(!grey.people.is_empty(), "the pose model finds the players");
    let config = IdentConfig::default();
    let err = enroll(
        &grey.image,
        &grey.people,
        &grey.parts,
        PersonChoice::LargestCentral,
        &config,
        "basketball1.png",
        ENROLLED_UNIX_NS,
    )
    .expect_err("no template from a grey image");
    assert!(
        matches!(err, IdentError::NoColourInformation { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("no colour information"), "{err}");

    // A colour template searched for in the grey image: no colour, not a random match.
    let bus = scene("bus.jpg");
    let template = enroll(
        &bus.image,
        &bus.people,
        &bus.parts,
        PersonChoice::LargestCentral,
        &config,
        "bus.jpg",
        ENROLLED_UNIX_NS,
    )
    .expect("bus template")
    .template;
    let decision = identify(&template, &candidates(&grey, &grey.image, &config)).expect("identify");
    assert!(decision.no_colour, "{}", show(&decision));
    assert_eq!(decision.best, None);
    assert_eq!(decision.verdict(), "no_colour");
}

#[test]
fn look_alikes_are_ambiguous_never_a_confident_wrong_match() {
    if !common::model_present("look_alikes_are_ambiguous") {
        return;
    }
    let scene = scene("bus.jpg");
    let config = IdentConfig::default();
    let templates = templates(&scene, &config);
    assert!(!templates.is_empty());
    let people = candidates(&scene, &scene.image, &config);
    // The target's own pixels with a small hue shift, or in shade or
    // brighter light: a second person in the same clothes, added as the
    // last candidate. A 2-degree copy and the shade twins must be
    // ambiguous; a 4-degree copy may also be told apart (measured in
    // docs/identification.md), but is never taken for the target.
    let mut not_ambiguous = Vec::new();
    for (copy, must_be_ambiguous) in [
        (Change::HueShift(1), true),
        (Change::HueShift(-1), true),
        (Change::Gain(0.85), true),
        (Change::Gain(1.15), true),
        (Change::HueShift(2), false),
        (Change::HueShift(-2), false),
    ] {
        for (target, template) in &templates {
            // The change covers the person only: the surroundings stay.
            let [x, y, w, h] = scene.people[*target].bbox().expect("bbox");
            let rect = opencv::core::Rect::new(
                (x - 0.2 * w) as i32,
                (y - 0.1 * h) as i32,
                (1.4 * w) as i32,
                (1.2 * h) as i32,
            );
            let copied = copy.apply_in(&scene.image, rect).expect("apply");
            let copies = candidates(&scene, &copied, &config);
            let mut with_copy = people.clone();
            with_copy.push(copies[*target].clone());
            let decision = identify(template, &with_copy).expect("identify");
            assert!(
                decision.best.is_none_or(|b| b == *target),
                "{}: someone else (the copy is last) was taken for person {target}: {}",
                copy.label(),
                show(&decision)
            );
            let ambiguous = decision.ambiguous && decision.contenders.contains(target);
            if !ambiguous && must_be_ambiguous {
                not_ambiguous.push(format!(
                    "{}: person {target} and the copy should be ambiguous: {}",
                    copy.label(),
                    show(&decision)
                ));
            }
        }
    }
    assert!(not_ambiguous.is_empty(), "{}", not_ambiguous.join("\n"));
}

#[test]
fn two_men_in_dark_suits_are_never_confused() {
    if !common::model_present("two_men_in_dark_suits_are_never_confused") {
        return;
    }
    // zidane.jpg: two men in black suits and white shirts.
    let scene = scene("zidane.jpg");
    let config = IdentConfig::default();
    let templates = templates(&scene, &config);
    let mut changes = vec![Change::Identity];
    changes.extend(Change::lighting_sweep());
    for change in changes {
        let changed = change.apply(&scene.image).expect("apply");
        let people = candidates(&scene, &changed, &config);
        for (target, template) in &templates {
            let decision = identify(template, &people).expect("identify");
            assert!(
                decision.best.is_none_or(|b| b == *target),
                "{}: template of person {target} matched someone else: {}",
                change.label(),
                show(&decision)
            );
        }
    }
}
