//! Simulated sensors shared by the integration tests.
#![allow(dead_code)] // each test crate uses a subset

use fluxcal::Params;

/// The `mag3300` profile's sensor: paper Table I with cubic scale factors
/// strong enough to matter (~2 % across ±50 µT).
pub fn poly3_sensor() -> Params {
    fluxcal::simulate::mag3300_params()
}

/// A MEMS magnetometer in raw counts: ~1000 counts per field radius, offsets
/// five times that, angles of a few degrees.
pub fn mems_sensor() -> Params {
    Params {
        k: [vec![1.0 / 1090.0], vec![1.0 / 1020.0], vec![1.0 / 980.0]],
        alpha_deg: 2.0,
        beta_deg: -1.5,
        gamma_deg: 3.0,
        offset: [5400.0, -4800.0, 6100.0],
    }
}

/// Runs `cmd` with `input` on standard input; returns its output. The input
/// is written from a thread, so a child that fills its stdout pipe first
/// cannot deadlock against the test.
pub fn with_stdin(cmd: &mut std::process::Command, input: &[u8]) -> std::process::Output {
    use std::io::Write;
    use std::process::Stdio;
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let input = input.to_vec();
    let writer = std::thread::spawn(move || {
        let _ = stdin.write_all(&input);
    });
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap();
    out
}
