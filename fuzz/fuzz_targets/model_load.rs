//! Model files on any bytes: the classifier model (`Model::from_json`) and a bare mixture
//! (`Gmm::from_json`). Never panics; a model that loads is usable without panicking (online
//! classification of finite, huge and non-finite wrenches, gap skips, scoring) and its JSON
//! round-trips to the same JSON.
#![no_main]

use contactd_classifier::{Model, OnlineClassifier, Output};
use contactd_gmm::Gmm;
use libfuzzer_sys::fuzz_target;

const WRENCHES: [[f64; 6]; 5] = [
    [0.0; 6],
    [1.5, -2.0, -12.0, 0.1, -0.2, 0.01],
    [1e300, -1e300, 1e-300, 0.0, 0.0, 0.0],
    [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0],
    [0.0, f64::INFINITY, 0.0, 0.0, 0.0, 0.0],
];

fn classifier(text: &str) {
    let Ok(model) = Model::from_json(text) else {
        return;
    };
    let json = model.to_json();
    let again = Model::from_json(&json).expect("a saved model loads");
    assert_eq!(again.to_json(), json, "model JSON round trip is not stable");
    let mut c = OnlineClassifier::new(&model);
    let mut out = Output::default();
    for (i, w) in WRENCHES.iter().cycle().take(40).enumerate() {
        c.step(w, &mut out);
        if i % 7 == 3 {
            c.skip(3);
        }
        if out.valid {
            let n = usize::from(out.n_phases);
            assert!(n <= contactd_classifier::MAX_PHASES);
            assert!(usize::from(out.decision) < n || out.decision == u8::MAX);
        }
    }
    c.skip(u32::MAX);
    c.reset();
}

fn mixture(text: &str) {
    let Ok(g) = Gmm::from_json(text) else {
        return;
    };
    let json = g.to_json();
    let again = Gmm::from_json(&json).expect("a saved mixture loads");
    assert_eq!(
        again.to_json(),
        json,
        "mixture JSON round trip is not stable"
    );
    let mut s = g.scorer();
    let mut resp = vec![0.0; g.n_components()];
    for w in WRENCHES {
        let x: Vec<f64> = w.iter().copied().cycle().take(g.dim()).collect();
        let _ = s.log_likelihood(&x);
        let _ = s.responsibilities(&x, &mut resp);
        // Wrong lengths are documented as NaN / -inf, never a panic.
        let _ = s.log_likelihood(&x[..x.len().saturating_sub(1)]);
        let _ = s.log_likelihood(&w);
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let text = String::from_utf8_lossy(rest);
    if which & 1 == 0 {
        classifier(&text);
    } else {
        mixture(&text);
    }
});
