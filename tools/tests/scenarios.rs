//! The scenario suite (`phil_tools::scenarios`), in process: every scenario through `ekf` and
//! `dead_reckoning` (the live feeder) and through WPILib's estimators
//! (`peers/wpilib_scenarios.py`, same inputs). Checks each scenario's stated bound on phil's
//! estimators and, in every scenario (none has absolute fixes), that `ekf`'s final error is
//! within 1 mm + 0.5 % of the distance travelled of dead reckoning's and within 1 mm of WPILib's.
//! Prints the table (`-- --nocapture`).

use std::path::Path;

use phil_tools::scenarios::{self, ESTIMATORS, TableRow};

const WORKSPACE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

#[test]
fn scenario_suite() {
    let all = scenarios::all();
    let wpilib =
        scenarios::run_wpilib(Path::new(WORKSPACE), &all).unwrap_or_else(|e| panic!("{e}"));
    let mut rows = Vec::new();
    let mut failures = Vec::new();
    for (sc, (wpilib_name, wpilib)) in all.iter().zip(&wpilib) {
        let mut scores = Vec::new();
        for name in ESTIMATORS {
            let (s, counters) =
                scenarios::run(sc, scenarios::estimator(name, &sc.geometry).as_mut());
            assert!(s.max_m.is_finite(), "{} / {name}: non-finite pose", sc.name);
            for c in &sc.checks {
                if let Err(e) = c.verify(&s, Some(&counters)) {
                    failures.push(format!("{} / {name}: {e}", sc.name));
                }
            }
            scores.push((name.to_string(), s));
        }
        let (ekf, dr) = (&scores[0].1, &scores[1].1);
        if let Err(e) = scenarios::ekf_vs_dead_reckoning(sc, ekf, dr) {
            failures.push(format!("{}: {e}", sc.name));
        }
        if let Err(e) = scenarios::ekf_vs_wpilib(ekf, wpilib) {
            failures.push(format!("{}: {e} ({wpilib_name})", sc.name));
        }
        scores.push(("wpilib".to_string(), *wpilib));
        rows.push(TableRow {
            scenario: sc,
            scores,
        });
    }
    eprintln!("{}", scenarios::markdown_table(&rows));
    assert!(failures.is_empty(), "\n{}", failures.join("\n"));
}
