//! Shared helpers for the benchmarks: the machine's single-core peak, FLOP counting, and a
//! printed table of GFLOP/s and % of peak next to criterion's timings.

use faer::{Accum, Mat, Par};
use std::time::Instant;

/// Measures the single-core peak in GFLOP/s as the best of repeated large matrix products
/// (faer's GEMM, sequential) over several sizes, for scalar `T` (f32 or f64). Takes about a
/// second. Best-of, not median: on a shared machine slower samples are interference, and a
/// kernel's "% of peak" must not exceed 100 % because the yardstick was measured too low.
pub fn single_core_peak_gflops<T>() -> f64
where
    T: faer::traits::RealField + Copy,
{
    let mut best = 0.0f64;
    for n in [256usize, 512, 768, 1024] {
        let a = Mat::<T>::from_fn(n, n, |i, j| {
            T::from_f64_impl(((i * 7 + j * 13) % 17) as f64 * 0.01)
        });
        let b = Mat::<T>::from_fn(n, n, |i, j| {
            T::from_f64_impl(((i * 3 + j * 5) % 11) as f64 * 0.01)
        });
        let mut c = Mat::<T>::zeros(n, n);
        let flops = 2.0 * (n * n * n) as f64;
        let reps = (2_000_000_000.0 / flops).clamp(3.0, 60.0) as usize;
        for _ in 0..reps {
            let t0 = Instant::now();
            faer::linalg::matmul::matmul(
                c.as_mut(),
                Accum::Replace,
                a.as_ref(),
                b.as_ref(),
                T::one_impl(),
                Par::Seq,
            );
            best = best.max(flops / t0.elapsed().as_secs_f64() / 1e9);
        }
    }
    best
}

/// Median of a slice of seconds.
pub fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let n = xs.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        xs[n / 2]
    } else {
        0.5 * (xs[n / 2 - 1] + xs[n / 2])
    }
}

/// Times `f` (after warm-up) and returns the median seconds per call over `reps` samples.
pub fn time_median<F: FnMut()>(mut f: F, reps: usize) -> f64 {
    for _ in 0..3 {
        f();
    }
    let mut v = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t0 = Instant::now();
        f();
        v.push(t0.elapsed().as_secs_f64());
    }
    median(v)
}

/// One row of a printed benchmark table.
pub struct Row {
    pub kernel: String,
    pub size: String,
    pub seconds_f32: f64,
    pub seconds_f64: f64,
    pub flops: f64,
}

/// Prints rows with GFLOP/s, % of the measured peaks and the f64/f32 time ratio.
pub fn print_table(title: &str, rows: &[Row], peak32: f64, peak64: f64) {
    println!("\n## {title}  (single-core peak: f32 {peak32:.1} GFLOP/s, f64 {peak64:.1} GFLOP/s)");
    println!(
        "| kernel | size | f32 µs | f64 µs | f32 GFLOP/s (% peak) | f64 GFLOP/s (% peak) | f64/f32 |"
    );
    println!("|---|---|---|---|---|---|---|");
    for r in rows {
        let g32 = r.flops / r.seconds_f32 / 1e9;
        let g64 = r.flops / r.seconds_f64 / 1e9;
        println!(
            "| {} | {} | {:.1} | {:.1} | {:.2} ({:.0} %) | {:.2} ({:.0} %) | {:.2} |",
            r.kernel,
            r.size,
            r.seconds_f32 * 1e6,
            r.seconds_f64 * 1e6,
            g32,
            100.0 * g32 / peak32,
            g64,
            100.0 * g64 / peak64,
            r.seconds_f64 / r.seconds_f32
        );
    }
}

/// The stream's rig and ground truth (rows and trajectory).
pub fn stream_truth(
    dir: &std::path::Path,
) -> (
    datasets::Dataset,
    calib::Rig,
    Vec<trajectory::NavStateRecord>,
    trajectory::Trajectory,
) {
    let ds = datasets::Dataset::open(dir).expect("open stream");
    let rig = ds.info().rig.clone().expect("rig");
    let rows = trajectory::read_euroc_states(ds.info().ground_truth.as_ref().unwrap()).unwrap();
    let gt = trajectory::Trajectory::from_poses(
        rows.iter()
            .map(|r| trajectory::StampedPose {
                t_ns: r.t_ns,
                pose: r.pose,
            })
            .collect(),
    );
    (ds, rig, rows, gt)
}

/// Runs `b` over the first `max_frames` frames of `ds` (single-thread pipeline) for the
/// per-frame benchmarks (smoother, filter); returns the output and the ATE RMSE after SE3
/// alignment against `gt`, m.
pub fn run_stream<S: geometry::Scalar>(
    b: &mut dyn backend::Backend<S>,
    ds: &datasets::Dataset,
    rig: &calib::Rig,
    gt: &trajectory::Trajectory,
    max_frames: usize,
) -> (backend::PipelineOutput<S>, f64) {
    let opts = backend::PipelineOptions {
        mode: backend::PipelineMode::SingleThread,
        vo: false,
        time_offset_ns: rig.time_offset_ns,
        stop: None,
        max_imu_gap_ns: backend::DEFAULT_MAX_IMU_GAP_NS,
        keep_estimates: true,
    };
    let mut n = 0usize;
    let items = ds.measurements().unwrap().take_while(move |m| {
        if let Ok(measurement::Measurement::Features(_)) = m {
            n += 1;
        }
        n <= max_frames
    });
    let out = backend::run_pipeline(b, items, &opts, &mut |_| {}).unwrap();
    let est = backend::estimates_trajectory(&out.estimates);
    let ev = eval::evaluate(
        gt,
        &est,
        &eval::EvalOptions {
            align: eval::AlignMode::Se3,
            ..Default::default()
        },
    )
    .unwrap();
    let ate = ev.report.ate.unwrap().rmse_m;
    (out, ate)
}
