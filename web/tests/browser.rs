//! The dashboard in a real headless Chromium (Debian's chromium and
//! chromium-driver, driven over WebDriver with fantoccini) while a simulated
//! cell pours: the overview shows the cell live, the cell view renders its
//! charts (H_a, profile, F/T) and paints the spectrogram waterfall, a target
//! set through the form starts a pour, the values move, the cell opened again
//! mid-pour shows the pour from its start, and a screenshot is saved in the
//! test output.

mod common;
use common::browser::{chromium, screenshot, setup_ui, text_containing, text_of};
use common::sim::SimSite;

use std::time::{Duration, Instant};

use fantoccini::Locator;
use pour_edge::simcell::container;

#[tokio::test(flavor = "multi_thread")]
async fn the_dashboard_shows_a_live_pour_and_sets_a_target() {
    setup_ui();

    // A site: one simulated cell, the inference service, the gateway.
    let site = SimSite::start(21, None).await;
    let addr = site.serve_ui().await;

    // Chromium through its WebDriver.
    let (_driver, c) = chromium(1280, 800).await;

    // Overview: the cell's card appears and is live.
    c.goto(&format!("http://{addr}/")).await.unwrap();
    c.wait()
        .at_most(Duration::from_secs(15))
        .for_element(Locator::Css(".card[data-cell=c1]"))
        .await
        .expect("the cell's card");
    let card = text_containing(&c, ".card[data-cell=c1]", "glass tumbler").await;
    assert!(card.contains("glass tumbler"), "{card}");
    assert_eq!(text_of(&c, "#conn").await, "live");

    // The cell view: charts render (uPlot canvases), a target starts a pour.
    c.goto(&format!("http://{addr}/#/cell/c1")).await.unwrap();
    c.wait()
        .at_most(Duration::from_secs(10))
        .for_element(Locator::Css("#chart-h canvas"))
        .await
        .expect("the H_a chart");
    assert!(c.find(Locator::Css("#chart-profile canvas")).await.is_ok());

    // The operator places container 2: the service takes it, the cell follows.
    let c2 = container("2").unwrap();
    c.wait()
        .at_most(Duration::from_secs(5))
        .for_element(Locator::Css("#container-choice option[value=c2]"))
        .await
        .expect("the catalogue in the container choice");
    c.find(Locator::Id("container-choice"))
        .await
        .unwrap()
        .select_by_value("c2")
        .await
        .unwrap();
    c.find(Locator::Css("#container-form button"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut title = String::new();
    while Instant::now() < deadline && !title.contains(&c2.name) {
        tokio::time::sleep(Duration::from_millis(200)).await;
        title = text_of(&c, "#cell-title").await;
    }
    assert!(title.contains(&c2.name), "{title}");
    assert!(text_of(&c, "#result").await.contains("container c2"));
    // The operator starts at once, while the scale (1 Hz, late) still
    // shows the cup that was there: the service must not take the swap for
    // the flow (cell/start_weight.rs).

    c.find(Locator::Id("target-value"))
        .await
        .unwrap()
        .send_keys("60")
        .await
        .unwrap();
    c.find(Locator::Css("#target-form button"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut result = String::new();
    while Instant::now() < deadline && !result.contains("accepted") {
        tokio::time::sleep(Duration::from_millis(200)).await;
        result = text_of(&c, "#result").await;
    }
    assert!(result.contains("accepted: Pouring"), "{result}");
    let before = text_of(&c, "#facts").await;
    tokio::time::sleep(Duration::from_secs(6)).await;
    let after = text_of(&c, "#facts").await;
    assert!(
        after.contains("Pouring") || after.contains("Stopping"),
        "{after}"
    );
    assert_ne!(before, after, "live values change during the pour");
    // The spectrogram waterfall has been painted and the F/T chart is there.
    let lit = c
        .execute(
            "const g = document.getElementById('waterfall').getContext('2d');
             const d = g.getImageData(0, 0, 600, 128).data; let n = 0;
             for (let i = 0; i < d.length; i += 4) if (d[i] + d[i + 1] + d[i + 2] > 0) n++;
             return n;",
            vec![],
        )
        .await
        .unwrap();
    assert!(
        lit.as_u64().unwrap_or(0) > 5_000,
        "waterfall pixels painted: {lit}"
    );
    assert!(c.find(Locator::Css("#chart-ft canvas")).await.is_ok());

    // Opened again mid-pour (issue 28, point 1): the H_a chart shows the
    // pour from its start within a second, not from the moment of opening.
    c.goto(&format!("http://{addr}/#/")).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    c.goto(&format!("http://{addr}/#/cell/c1")).await.unwrap();
    let opened = Instant::now();
    let span = "return series && series[0].length > 1 ? series[0][series[0].length - 1] - series[0][0] : 0;";
    let mut covered = 0.0;
    while opened.elapsed() < Duration::from_secs(1) && covered < 5.0 {
        covered = c
            .execute(span, vec![])
            .await
            .unwrap()
            .as_f64()
            .unwrap_or(0.0);
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    println!(
        "reopened mid-pour: the H_a chart covers {covered:.1} s after {:?}",
        opened.elapsed()
    );
    assert!(
        covered >= 5.0,
        "the chart covers {covered:.1} s of a pour 6 s old"
    );

    // Usable at 1280x800 and on a portrait tablet: nothing wider than the window.
    for (w, h, name) in [
        (1280, 800, "dashboard-cell.png"),
        (800, 1280, "dashboard-tablet.png"),
    ] {
        c.set_window_size(w, h).await.unwrap();
        tokio::time::sleep(Duration::from_millis(700)).await;
        screenshot(&c, name).await;
    }
    let _ = c.close().await;
}
