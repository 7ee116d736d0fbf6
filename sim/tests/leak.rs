//! The source bottle tells nothing about the target: over the training
//! recipes, the target's room is uncorrelated with the bottle's fill, the
//! planned flow and how long the liquid flows (all three reach a model
//! through the F/T sensor).

use pour_sim::dataset::{PourSpec, recipe};
use pour_sim::{Cell, StepOutput};

/// What the F/T channel could give away about one pour.
struct Observed {
    room_ml: f64,
    source_fill_ml: f64,
    nominal_flow_ml_s: f64,
    flow_s: f64,
}

/// Runs the pour as the dataset does and measures how long liquid left the
/// bottle.
fn observe(spec: &PourSpec) -> Observed {
    let c = &spec.scenario.container;
    let mut cell = Cell::new(spec.scenario.clone()).unwrap();
    let source_fill_ml = cell.truth().source_volume_ml;
    let mut driver = spec.driver();
    let mut out = StepOutput::default();
    let (mut first, mut last) = (None, 0.0);
    while cell.time_s() < 60.0 {
        driver.drive(&mut cell);
        cell.step(0.016, &mut out);
        if out.truth.flow_ml_s > 0.0 {
            first.get_or_insert(out.truth.time_s);
            last = out.truth.time_s;
        }
        if driver.stopped() && out.truth.flow_ml_s == 0.0 && out.truth.tilt_deg == 0.0 {
            break;
        }
    }
    Observed {
        room_ml: c.volume_ml() - c.volume_at(spec.scenario.initial_fill_mm),
        source_fill_ml,
        nominal_flow_ml_s: cell.nominal_flow_ml_s(),
        flow_s: first.map_or(0.0, |f| last - f),
    }
}

fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let cov: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f64 = y.iter().map(|b| (b - my).powi(2)).sum();
    cov / (vx * vy).sqrt()
}

/// |r| between the room and each observable, over the whole recipe.
fn correlations(name: &str) -> [f64; 3] {
    let pours = recipe(name, 1, None).unwrap();
    let half = pours.len() / 2;
    let observed: Vec<Observed> = std::thread::scope(|s| {
        let parts: Vec<_> = pours
            .chunks(half)
            .map(|chunk| s.spawn(move || chunk.iter().map(observe).collect::<Vec<_>>()))
            .collect();
        parts.into_iter().flat_map(|p| p.join().unwrap()).collect()
    });
    let room: Vec<f64> = observed.iter().map(|o| o.room_ml).collect();
    let of = |f: fn(&Observed) -> f64| pearson(&room, &observed.iter().map(f).collect::<Vec<_>>());
    [
        of(|o| o.source_fill_ml),
        of(|o| o.nominal_flow_ml_s),
        of(|o| o.flow_s),
    ]
}

#[test]
fn the_training_pours_do_not_encode_the_targets_room() {
    let r = correlations("train");
    println!("train: r(room, source fill / nominal flow / flow duration) = {r:.3?}");
    for (what, r) in ["source fill", "nominal flow", "flow duration"]
        .iter()
        .zip(r)
    {
        assert!(r.abs() < 0.1, "train: r(room, {what}) = {r:.3}");
    }
}

#[test]
fn the_near_full_recipe_draws_the_bottle_independently_too() {
    // Half of train-full pours until nearly full, so its flow duration
    // follows the room by design; the bottle and the flow must not.
    let r = correlations("train-full");
    println!("train-full: r(room, source fill / nominal flow / flow duration) = {r:.3?}");
    assert!(
        r[0].abs() < 0.1,
        "train-full: r(room, source fill) = {:.3}",
        r[0]
    );
    assert!(
        r[1].abs() < 0.1,
        "train-full: r(room, nominal flow) = {:.3}",
        r[1]
    );
}
