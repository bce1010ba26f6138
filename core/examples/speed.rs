use std::time::Instant;
fn main() {
    let n = 335_000;
    let a: Vec<f32> = (0..n).map(|i| (i % 255) as f32).collect();
    let t = Instant::now();
    let mut s = 0.0f32;
    for _ in 0..100 { for x in &a { s += x.sqrt(); } }
    println!("sqrt-sum {:.3} ns/elem ({s})", t.elapsed().as_secs_f64() * 1e9 / (100.0 * n as f64));
    let t = Instant::now();
    let mut out = vec![0u8; n];
    for _ in 0..100 { for (o, x) in out.iter_mut().zip(&a) { *o = (127.0 + 2.0 * (x - 100.0)).round().clamp(0.0, 255.0) as u8; } }
    println!("round-clamp {:.3} ns/elem {}", t.elapsed().as_secs_f64() * 1e9 / (100.0 * n as f64), out[5]);
}
