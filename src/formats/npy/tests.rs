//! Tests of the `.npy` reader and writer: header bytes as numpy writes them, round trips, other
//! dtypes and versions, and the refusal of malformed, truncated or absurdly shaped files before
//! allocating.

use super::*;

fn npy(header: &str, body: &[u8], version: u8) -> Vec<u8> {
    let mut v = MAGIC.to_vec();
    v.extend_from_slice(&[version, 0]);
    if version == 1 {
        v.extend_from_slice(&(header.len() as u16).to_le_bytes());
    } else {
        v.extend_from_slice(&(header.len() as u32).to_le_bytes());
    }
    v.extend_from_slice(header.as_bytes());
    v.extend_from_slice(body);
    v
}

fn f8_body(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[test]
fn header_bytes_match_numpy_for_2x3() {
    let mut out = Vec::new();
    write_f64(&mut out, &[2, 3], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
    // numpy 2.4: np.save(f, np.arange(6.0).reshape(2, 3)) -> 128-byte preamble.
    let dict = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }";
    let mut expect = b"\x93NUMPY\x01\x00v\x00".to_vec();
    expect.extend_from_slice(dict.as_bytes());
    expect.extend(std::iter::repeat_n(b' ', 128 - 10 - dict.len() - 1));
    expect.push(b'\n');
    assert_eq!(expect.len(), 128);
    assert_eq!(&out[..128], &expect[..]);
    assert_eq!(out.len(), 128 + 48);
    assert_eq!(&out[128..136], &0.0f64.to_le_bytes());
    assert_eq!(&out[168..176], &5.0f64.to_le_bytes());
}

#[test]
fn header_lengths_match_numpy() {
    // numpy 2.4 preamble lengths for (), (3,), (126000, 22).
    for shape in [&[][..], &[3], &[126_000, 22]] {
        let h = header_bytes(shape).unwrap();
        assert_eq!(h.len(), 128, "{shape:?}");
        assert_eq!(h.last(), Some(&b'\n'));
        assert_eq!(h[8..10], [118, 0]);
    }
    let h = header_bytes(&[]).unwrap();
    assert!(h.starts_with(
        b"\x93NUMPY\x01\x00v\x00{'descr': '<f8', 'fortran_order': False, 'shape': (), }"
    ));
    let h = header_bytes(&[3]).unwrap();
    assert!(String::from_utf8_lossy(&h).contains("'shape': (3,), }"));
}

#[test]
fn round_trip() {
    let data: Vec<f64> = (0..24).map(|i| f64::from(i) * 0.5 - 3.25).collect();
    let mut out = Vec::new();
    write_f64(&mut out, &[2, 3, 4], &data).unwrap();
    assert_eq!(out.len() % 8, 0);
    let (shape, back) = read_f64(&out[..]).unwrap();
    assert_eq!(shape, vec![2, 3, 4]);
    assert_eq!(back, data);
    // Special values survive bit-exactly.
    let special = [f64::NAN, f64::INFINITY, -0.0, f64::MIN_POSITIVE, 1e300];
    let mut out = Vec::new();
    write_f64(&mut out, &[5], &special).unwrap();
    let (_, back) = read_f64(&out[..]).unwrap();
    let bits: Vec<u64> = back.iter().map(|v| v.to_bits()).collect();
    let expect: Vec<u64> = special.iter().map(|v| v.to_bits()).collect();
    assert_eq!(bits, expect);
    // Scalar and empty arrays.
    let mut out = Vec::new();
    write_f64(&mut out, &[], &[7.5]).unwrap();
    assert_eq!(read_f64(&out[..]).unwrap(), (vec![], vec![7.5]));
    let mut out = Vec::new();
    write_f64(&mut out, &[0, 22], &[]).unwrap();
    assert_eq!(read_f64(&out[..]).unwrap(), (vec![0, 22], vec![]));
}

#[test]
fn write_refuses_shape_mismatch() {
    let err = write_f64(Vec::new(), &[2, 3], &[1.0; 5]).unwrap_err();
    assert_eq!(
        err.to_string(),
        "shape [2, 3] holds 6 elements, but 5 values were given"
    );
    assert!(matches!(
        write_f64(Vec::new(), &[usize::MAX, 2], &[]),
        Err(NpyError::ShapeMismatch { .. })
    ));
}

#[test]
fn reads_f4_and_v2_v3_and_any_key_order() {
    let body: Vec<u8> = [1.5f32, -2.0, 0.1]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let h = "{'shape': (3,), 'fortran_order': False, 'descr': '<f4'}\n";
    let (shape, v) = read_f64(&npy(h, &body, 1)[..]).unwrap();
    assert_eq!(shape, vec![3]);
    assert_eq!(v, vec![1.5, -2.0, f64::from(0.1f32)]);
    let h = "{\"descr\": \"<f8\", \"fortran_order\": False, \"shape\": (1, 2)}";
    for version in [2, 3] {
        let (shape, v) = read_f64(&npy(h, &f8_body(&[4.0, 5.0]), version)[..]).unwrap();
        assert_eq!((shape, v), (vec![1, 2], vec![4.0, 5.0]));
    }
}

fn read_err(bytes: &[u8]) -> String {
    read_f64(bytes).unwrap_err().to_string()
}

#[test]
fn refusals() {
    let ok = "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), }";
    let one = f8_body(&[1.0]);
    assert!(read_f64(&npy(ok, &one, 1)[..]).is_ok());

    let e = read_err(&npy(
        "{'descr': '<f8', 'fortran_order': True, 'shape': (1,), }",
        &one,
        1,
    ));
    assert!(e.contains("fortran_order is True"), "{e}");
    let e = read_err(&npy(
        "{'descr': '>f8', 'fortran_order': False, 'shape': (1,), }",
        &one,
        1,
    ));
    assert!(e.contains("\">f8\": big-endian"), "{e}");
    let e = read_err(&npy(
        "{'descr': '|O', 'fortran_order': False, 'shape': (1,), }",
        &one,
        1,
    ));
    assert!(e.contains("object arrays"), "{e}");
    let e = read_err(&npy(
        "{'descr': '|u1', 'fortran_order': False, 'shape': (1,), }",
        &one,
        1,
    ));
    assert!(e.contains("unsupported .npy dtype \"|u1\""), "{e}");
    let e = read_err(&npy(
        "{'descr': [('a', '<f8')], 'fortran_order': False, 'shape': (1,), }",
        &one,
        1,
    ));
    assert!(e.contains("structured dtypes"), "{e}");

    let mut v4 = npy(ok, &one, 1);
    v4[6] = 4;
    assert_eq!(
        read_err(&v4),
        "unsupported .npy format version 4.0; supported: 1.0, 2.0, 3.0"
    );
    let mut v11 = npy(ok, &one, 1);
    v11[7] = 1;
    assert!(read_err(&v11).contains("version 1.1"));

    let e = read_err(b"PK\x03\x04zipfile");
    assert!(
        e.starts_with("not a .npy file: starts with [50, 4b, 03, 04, 7a, 69]"),
        "{e}"
    );
    assert_eq!(
        read_err(b"\x93NUM"),
        "truncated .npy data: magic needs 6 bytes, only 4 present"
    );
    assert!(read_err(b"").contains("magic needs 6 bytes, only 0"));
}

#[test]
fn truncated_body_and_header() {
    let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2), }";
    let e = read_err(&npy(h, &f8_body(&[1.0, 2.0, 3.0]), 1));
    assert_eq!(
        e,
        "truncated .npy data: array data needs 32 bytes, only 24 present"
    );
    let full = npy(h, &[], 1);
    let e = read_err(&full[..full.len() - 5]);
    assert!(e.contains("header needs"), "{e}");
    let e = read_err(&full[..9]);
    assert!(e.contains("header length needs 2 bytes, only 1"), "{e}");
}

#[test]
fn absurd_shapes_fail_before_allocating() {
    let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296), }";
    assert!(read_err(&npy(h, &[], 1)).contains("is absurd"));
    let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (2305843009213693952,), }";
    assert!(read_err(&npy(h, &[], 1)).contains("is absurd"));
    let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (99999999999999999999,), }";
    assert!(read_err(&npy(h, &[], 1)).contains("does not fit in 64 bits"));
    // Large but representable claim over a tiny body: truncated, not OOM.
    let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000000,), }";
    let e = read_err(&npy(h, &f8_body(&[1.0]), 1));
    assert_eq!(
        e,
        "truncated .npy data: array data needs 8000000000000 bytes, only 8 present"
    );
    // Huge declared header length.
    let mut v = MAGIC.to_vec();
    v.extend_from_slice(&[2, 0]);
    v.extend_from_slice(&u32::MAX.to_le_bytes());
    assert!(read_err(&v).contains("exceeds the limit"));
    let dims = vec!["1"; 65].join(", ");
    let h = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({dims}), }}");
    assert!(read_err(&npy(&h, &[], 1)).contains("65 dimensions"));
}

#[test]
fn malformed_headers() {
    let cases = [
        ("'descr': '<f8'", "expected '{'"),
        (
            "{'descr': '<f8', 'fortran_order': False}",
            "missing key 'shape'",
        ),
        (
            "{'descr': '<f8', 'shape': (1,)}",
            "missing key 'fortran_order'",
        ),
        (
            "{'descr': '<f8', 'descr': '<f8', 'fortran_order': False, 'shape': (1,)}",
            "appears twice",
        ),
        (
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), 'x': 1}",
            "unexpected key 'x'",
        ),
        (
            "{'descr': '<f8', 'fortran_order': 0, 'shape': (1,)}",
            "unexpected value \"0\"",
        ),
        (
            "{'descr': '<f8', 'fortran_order': False, 'shape': [1]}",
            "key 'shape' holds a list",
        ),
        (
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1)}",
            "not a tuple",
        ),
        (
            "{'descr': '<f8', 'fortran_order': False, 'shape': (-1,)}",
            "not a non-negative integer",
        ),
        (
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1,,)}",
            "not a non-negative integer",
        ),
        (
            "{'descr': '<f8', 'fortran_order': 'no', 'shape': (1,)}",
            "wrong type",
        ),
        (
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1,)} x",
            "text after the closing",
        ),
        ("{'descr: '<f8'}", "unexpected key 'descr: '"),
        ("{'descr", "unterminated string"),
        ("{'descr' '<f8'}", "expected ':'"),
    ];
    for (h, want) in cases {
        let e = read_err(&npy(h, &f8_body(&[1.0]), 1));
        assert!(e.starts_with("malformed .npy header: "), "{h}: {e}");
        assert!(e.contains(want), "{h}: {e}");
    }
}

#[test]
fn stream_of_two_arrays() {
    let mut out = Vec::new();
    write_f64(&mut out, &[1], &[1.0]).unwrap();
    write_f64(&mut out, &[2], &[2.0, 3.0]).unwrap();
    let mut r = &out[..];
    assert_eq!(read_f64(&mut r).unwrap(), (vec![1], vec![1.0]));
    assert_eq!(read_f64(&mut r).unwrap(), (vec![2], vec![2.0, 3.0]));
    assert!(r.is_empty());
}

#[test]
fn files_name_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cal.npy");
    write_f64_file(&path, &[2, 2], &[1.0, 2.0, 3.0, 4.0]).unwrap();
    assert_eq!(
        read_f64_file(&path).unwrap(),
        (vec![2, 2], vec![1.0, 2.0, 3.0, 4.0])
    );
    let mut bytes = std::fs::read(&path).unwrap();
    bytes.push(0);
    std::fs::write(&path, &bytes).unwrap();
    let e = read_f64_file(&path).unwrap_err().to_string();
    assert!(
        e.ends_with("cal.npy: 1 unexpected byte(s) after the array data"),
        "{e}"
    );
    bytes.truncate(bytes.len() - 9);
    std::fs::write(&path, &bytes).unwrap();
    let e = read_f64_file(&path).unwrap_err().to_string();
    assert!(
        e.contains("cal.npy: truncated .npy data: array data needs 32 bytes, only 24"),
        "{e}"
    );
    let missing = dir.path().join("missing.npy");
    let e = read_f64_file(&missing).unwrap_err().to_string();
    assert!(
        e.contains("missing.npy: I/O error while opening the file"),
        "{e}"
    );
    let e = write_f64_file(&dir.path().join("no/x.npy"), &[1], &[1.0])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("x.npy: I/O error while creating the file"),
        "{e}"
    );
    let e = write_f64_file(&path, &[3], &[1.0]).unwrap_err().to_string();
    assert!(e.contains("cal.npy: shape [3] holds 3 elements"), "{e}");
}
