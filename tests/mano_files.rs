//! The user's model files: the original-format MANO pickle fixture against its expected arrays,
//! npz round trips, and every kind of malformed input mapped to its typed error.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test and bench scaffolding

use hand_model::io::{self, ArrayData, RawArray, RawModel};
use hand_model::model::LoadOptions;
use hand_model::{HandModel, HandParams, ModelError};
use std::path::Path;

const PKL: &str = "tests/fixtures/mano_format_small_right.pkl";
const EXPECTED: &str = "tests/fixtures/mano_format_small_right.expected.npz";
const TIPS: [usize; 5] = [3, 7, 11, 15, 19];

fn opts() -> LoadOptions {
    LoadOptions { fingertip_ids: Some(TIPS), ..Default::default() }
}

#[test]
fn fixture_pickle_equals_its_expected_arrays_exactly() {
    let pkl = io::read_raw(Path::new(PKL)).unwrap();
    let npz = io::read_raw(Path::new(EXPECTED)).unwrap();
    assert_eq!(npz.arrays.len(), 11);
    for (key, want) in &npz.arrays {
        let got = pkl.arrays.get(key).unwrap_or_else(|| panic!("pickle lacks {key}"));
        assert_eq!(got.shape, want.shape, "{key}");
        assert_eq!(got.data, want.data, "{key}: values differ");
    }
    assert_eq!(pkl.strings.get("bs_style").map(String::as_str), Some("lbs"));
    assert_eq!(pkl.strings.get("bs_type").map(String::as_str), Some("lrotmin"));
    // The chumpy/scipy objects really were what was decoded.
    assert_eq!(pkl.arrays["shapedirs"].shape, vec![24, 3, 10]);
    assert_eq!(pkl.arrays["J_regressor"].shape, vec![16, 24]);
    let a = HandModel::from_raw(&pkl, &opts()).unwrap();
    let b = HandModel::from_raw(&npz, &opts()).unwrap();
    assert_eq!(a.v_template, b.v_template);
    assert_eq!(a.posedirs, b.posedirs);
    assert_eq!(a.faces, b.faces);
    assert_eq!(a.parents, hand_model::model::MANO_PARENTS);
}

#[test]
fn converted_npz_round_trips() {
    let m = HandModel::load(Path::new(PKL), &opts()).unwrap();
    let bytes = m.to_npz_bytes().unwrap();
    let raw = io::decode_raw(&bytes).unwrap();
    let back = HandModel::from_raw(&raw, &LoadOptions::default()).unwrap();
    assert_eq!(back.fingertip_ids, TIPS); // stored in the file
    assert_eq!(back.v_template, m.v_template);
    assert_eq!(back.j_regressor, m.j_regressor);
    assert_eq!(back.hands_components, m.hands_components);
    let p = HandParams { trans: [0.1, 0.0, 0.3], global_orient: [0.2, -0.4, 0.1], ..HandParams::zeros() };
    assert_eq!(back.forward(&p).vertices, m.forward(&p).vertices);
}

#[test]
fn truncated_pickles_are_typed_errors_at_every_cut() {
    let bytes = std::fs::read(PKL).unwrap();
    let mut truncated = 0;
    for cut in (0..bytes.len() - 1).step_by(97).chain([1, 2, 3, bytes.len() - 2, bytes.len() - 1]) {
        match io::decode_raw(&bytes[..cut]) {
            Err(ModelError::Pickle(hand_model::io::pickle::PickleError::Truncated { .. })) => truncated += 1,
            Err(ModelError::Pickle(_)) | Err(ModelError::UnknownFormat { .. }) => {}
            Err(e) => panic!("cut {cut}: unexpected error kind {e}"),
            Ok(_) => panic!("cut {cut}: a truncated pickle decoded"),
        }
    }
    assert!(truncated > 1000, "{truncated}");
}

#[test]
fn corrupted_pickles_never_panic() {
    let bytes = std::fs::read(PKL).unwrap();
    let mut g = hand_model::testing::XorShift::new(0x1234_5678_9abc_def1);
    let mut rejected = 0;
    for _ in 0..400 {
        let mut b = bytes.clone();
        for _ in 0..3 {
            let s = g.next_u64();
            let at = (s % b.len() as u64) as usize;
            b[at] ^= (s >> 32) as u8 | 1;
        }
        // Either an error, or (a flipped byte inside raw array data) a model that still
        // validates or is rejected with a typed error; never a panic.
        match io::decode_raw(&b).and_then(|raw| HandModel::from_raw(&raw, &opts())) {
            Ok(_) => {}
            Err(_) => rejected += 1,
        }
    }
    assert!(rejected > 0);
}

#[test]
fn a_pickle_naming_code_is_refused() {
    let bytes = std::fs::read(PKL).unwrap();
    let needle = b"chumpy.ch\nCh\n";
    let at = bytes.windows(needle.len()).position(|w| w == needle).unwrap();
    let mut evil = bytes[..at].to_vec();
    evil.extend_from_slice(b"os\nsystem\n");
    evil.extend_from_slice(&bytes[at + needle.len()..]);
    match io::decode_raw(&evil) {
        Err(ModelError::Pickle(hand_model::io::pickle::PickleError::ForbiddenGlobal { module, name, .. })) => {
            assert_eq!((module.as_str(), name.as_str()), ("os", "system"));
        }
        other => panic!("expected ForbiddenGlobal, got {other:?}"),
    }
}

#[test]
fn npz_garbage_and_truncation_are_typed_errors() {
    let bytes = std::fs::read(EXPECTED).unwrap();
    for cut in [10, bytes.len() / 3, bytes.len() - 30] {
        assert!(matches!(io::decode_raw(&bytes[..cut]), Err(ModelError::Npz { .. })), "cut {cut}");
    }
    assert!(matches!(io::decode_raw(b"hello"), Err(ModelError::UnknownFormat { .. })));
    assert!(matches!(HandModel::load(Path::new("tests/fixtures/none.npz"), &opts()), Err(ModelError::Io { .. })));
}

fn fixture_raw() -> RawModel {
    io::read_raw(Path::new(EXPECTED)).unwrap()
}

fn with(f: impl FnOnce(&mut RawModel)) -> Result<HandModel, ModelError> {
    let mut raw = fixture_raw();
    f(&mut raw);
    HandModel::from_raw(&raw, &opts())
}

#[test]
fn every_validation_problem_has_its_variant() {
    assert!(with(|_| {}).is_ok());
    assert!(matches!(with(|r| { r.arrays.remove("posedirs"); }), Err(ModelError::MissingKey { key }) if key == "posedirs"));
    assert!(matches!(
        with(|r| r.arrays.get_mut("weights").unwrap().shape = vec![16, 24]),
        Err(ModelError::WrongShape { key, .. }) if key == "weights"
    ));
    assert!(matches!(
        with(|r| {
            r.arrays.insert("f".into(), RawArray { shape: vec![30, 3], dtype: "<f8".into(), data: ArrayData::Float(vec![0.0; 90]) });
        }),
        Err(ModelError::WrongDtype { key, .. }) if key == "f"
    ));
    assert!(matches!(
        with(|r| {
            if let ArrayData::Float(v) = &mut r.arrays.get_mut("v_template").unwrap().data {
                v[7] = f64::NAN;
            }
        }),
        Err(ModelError::NonFinite { key, index: 7, .. }) if key == "v_template"
    ));
    assert!(matches!(
        with(|r| {
            if let ArrayData::Int(v) = &mut r.arrays.get_mut("kintree_table").unwrap().data {
                v[5] = 9; // joint 5's parent after it
            }
        }),
        Err(ModelError::BadParents { joint: 5, parent: 9, .. })
    ));
    assert!(matches!(
        with(|r| {
            if let ArrayData::Int(v) = &mut r.arrays.get_mut("f").unwrap().data {
                v[4] = 24;
            }
        }),
        Err(ModelError::FaceIndexOutOfRange { face: 1, index: 24, n_vertices: 24 })
    ));
    let no_tips = HandModel::from_raw(&fixture_raw(), &LoadOptions::default());
    assert!(matches!(no_tips, Err(ModelError::FingertipOutOfRange { index: 744, n_vertices: 24 })));
}

#[test]
fn mirrored_model_with_mirrored_parameters_gives_the_mirrored_hand() {
    let right = hand_model::builtin::load().unwrap();
    let left = right.mirrored();
    assert_eq!(left.side, hand_model::Side::Left);
    let p = HandParams::try_from_slice(&(0..61).map(|i| ((i * 37 % 11) as f64 - 5.0) * 0.05).collect::<Vec<_>>()).unwrap();
    let (r, l) = (right.forward(&p), left.forward(&p.mirrored()));
    for (a, b) in r.vertices.iter().zip(&l.vertices) {
        assert!((a[0] + b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12 && (a[2] - b[2]).abs() < 1e-12);
    }
    // MANO_LEFT ships the right hand's shapedirs x rows; the fix negates them.
    let mut buggy = left.clone();
    for v in 0..buggy.n_vertices {
        for b in 0..10 {
            buggy.shapedirs[v * 30 + b] = right.shapedirs[v * 30 + b];
        }
    }
    assert!(buggy.fix_left_shapedirs(&right));
    assert_eq!(buggy.shapedirs, left.shapedirs);
    assert!(!left.clone().fix_left_shapedirs(&right));
}

#[test]
fn a_huge_declared_shape_is_an_error_not_an_allocation() {
    // hands_mean is pickled with shape (45,) as BININT1 45, TUPLE1; declare (2³¹−1,) instead.
    let bytes = std::fs::read(PKL).unwrap();
    let key = b"U\nhands_mean";
    let at = bytes.windows(key.len()).position(|w| w == key).unwrap();
    let rel = bytes[at..].windows(3).position(|w| w == b"K-\x85").unwrap();
    let mut b = bytes[..at + rel].to_vec();
    b.extend_from_slice(b"J\xff\xff\xff\x7f\x85");
    b.extend_from_slice(&bytes[at + rel + 3..]);
    match io::decode_raw(&b) {
        Err(ModelError::BadObject { key, .. }) => assert_eq!(key, "hands_mean"),
        other => panic!("expected BadObject, got {other:?}"),
    }
}

#[test]
fn mano_left_beside_mano_right_gets_the_shapedirs_fix() {
    let right = hand_model::builtin::load().unwrap();
    let left = right.mirrored();
    let mut buggy = left.clone();
    for v in 0..buggy.n_vertices {
        for b in 0..10 {
            buggy.shapedirs[v * 30 + b] = right.shapedirs[v * 30 + b];
        }
    }
    let dir = std::env::temp_dir().join(format!("evhandfit-left-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("MANO_LEFT.npz"), buggy.to_npz_bytes().unwrap()).unwrap();
    // Alone, the left file cannot be fixed (nothing to compare with).
    let alone = HandModel::load(&dir.join("MANO_LEFT.npz"), &LoadOptions::default()).unwrap();
    assert_eq!(alone.side, hand_model::Side::Left);
    assert!(!alone.left_fix_applied());
    std::fs::write(dir.join("MANO_RIGHT.npz"), right.to_npz_bytes().unwrap()).unwrap();
    let fixed = HandModel::load(&dir.join("MANO_LEFT.npz"), &LoadOptions::default()).unwrap();
    assert!(fixed.left_fix_applied());
    assert_eq!(fixed.shapedirs, left.shapedirs);
}
