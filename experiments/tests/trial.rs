//! Closed-loop trials through the committed MP-Net: the runner reaches
//! targets and reconstructs shapes as the product promises.

use pour_experiments::study::{self, ModelRef};
use pour_experiments::suite::{self, RunInfo};
use pour_experiments::trial::{self, Condition, Trial};
use pour_experiments::{shape, studies};
use pour_proto::v1::PourState;
use pour_sim::container::Container;

fn mpnet() -> &'static std::path::Path {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../models/mpnet.onnx").as_ref()
}

#[test]
fn a_pour_into_container_1_ends_within_5_mm_of_its_target() {
    let t = Trial {
        condition: Condition::default(),
        seed: 1000,
    };
    let r = trial::run(mpnet(), &t, true).unwrap();
    assert_eq!(r.outcome, PourState::Done, "{r:?}");
    assert!(r.h_error_mm.abs() <= 5.0, "{r:?}");
    assert_eq!(r.stopped_by, Some("target"), "{r:?}");
    // The trace follows the pour: estimates that converge on the truth.
    let last = r.trace.last().unwrap();
    assert!((last.estimate_mm - last.truth_mm).abs() < 8.0, "{last:?}");
    assert!(r.trace.len() > 200, "{} estimates", r.trace.len());
}

#[test]
fn a_pour_to_85_percent_leaves_a_profile_over_most_of_the_height() {
    let glass = Container::builtin(1).unwrap();
    let t = Trial {
        condition: Condition {
            target_h_air_mm: (0.15 * glass.height_mm()) as f32,
            ..Condition::default()
        },
        seed: 1001,
    };
    let r = trial::run(mpnet(), &t, false).unwrap();
    let profile = r.profile.as_ref().expect("a final profile");
    assert!(profile.r#final, "{profile:?}");
    let span = f64::from(profile.valid_to_mm - profile.valid_from_mm);
    assert!(span >= 0.6 * glass.height_mm(), "{profile:?}");
    // The shape study's target is 3 mm of mean radius error from 10 to 90 %
    // of the height over five pours (docs/results/experiments.md); one pour
    // gets a millimetre more (this one: about 3.0 mm; a biased poured mass
    // once made it 7-12 mm).
    let e = shape::shape_error(profile, &glass).unwrap();
    assert!(e.bands_mm.iter().all(|b| b.is_finite()), "{e:?}");
    assert!(e.mean_mm <= 4.0, "{e:?}");
}

#[test]
fn a_study_run_writes_its_table_figure_and_trials() {
    let mut study = studies::containers();
    study.conditions.truncate(2);
    let models = [
        ModelRef {
            name: "MP-Net".into(),
            path: mpnet().to_owned(),
            only_in: Vec::new(),
        },
        // Named for another study only: no pours here, no column in the table.
        ModelRef {
            name: "AP-Net*".into(),
            path: mpnet().to_owned(),
            only_in: vec!["noise-levels".into()],
        },
    ];
    let outcomes = study::run_all(study::jobs(&study, &models, 1), 2, || {});
    assert_eq!(outcomes.len(), 2);
    assert!(outcomes.iter().all(|o| o.job.model == "MP-Net"));
    let dir = tempfile::tempdir().unwrap();
    let figures = dir.path().join("experiments");
    let info = RunInfo {
        trials: 1,
        threads: 2,
        seconds: 1.0,
        command: "test".into(),
    };
    let doc = suite::document(&[study], &outcomes, &models, &info, &figures).unwrap();
    assert!(doc.contains("| 1 | ") && doc.contains("| 2 | "), "{doc}");
    assert!(doc.contains("container 1 (known)"), "{doc}");
    assert!(doc.contains("Stopped by: target 2."), "{doc}");
    assert!(!doc.contains("AP-Net* \\|ΔH_a"), "{doc}");
    let csv = std::fs::read_to_string(figures.join("trials.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    let png = std::fs::read(figures.join("containers.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn an_unknown_container_is_an_error_not_a_panic() {
    let t = Trial {
        condition: Condition {
            container: 12,
            ..Condition::default()
        },
        seed: 1,
    };
    let e = trial::run(mpnet(), &t, false).unwrap_err();
    assert!(e.to_string().contains("12"), "{e}");
}
