//! After warm-up, the model and uncertainty code allocate nothing on the Rust heap per frame pair.
//! A counting global allocator observes every allocation of this test binary.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: delegates to the system allocator and only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

use vouch::core::{
    Attitude, Estimator, EstimatorConfig, FrameInput, FrameSample, Intrinsics, KeypointPair,
    ModelKind, Mount, PairObservation, StepInput, UncertaintyModel,
};

#[test]
fn model_and_uncertainty_allocate_nothing_after_warm_up() {
    for model in [ModelKind::Attitude, ModelKind::Nadir] {
        let cfg = EstimatorConfig {
            model,
            intrinsics: Intrinsics::centred(1109.0, 1920, 1080),
            mount: Mount::downward(),
            uncertainty: UncertaintyModel::default(),
        };
        let mut est = Estimator::new(cfg);
        let mut obs = PairObservation::with_capacity(512);
        let frame = |id: u64| FrameSample {
            frame_id: id,
            t_us: id * 250_000,
            sensors: FrameInput {
                attitude: Attitude::from_deg(1.0, -2.0, 30.0),
                depth_m: 50.0,
            },
        };
        let run = |est: &mut Estimator, obs: &mut PairObservation, i: u64| {
            // refill the caller-owned inlier buffer as the front end does
            obs.pairs.clear();
            for k in 0..400 {
                let x = f64::from(k % 40) * 45.0 + 20.0;
                let y = f64::from(k / 40) * 100.0 + 30.0;
                obs.pairs.push(KeypointPair {
                    prev_px: [x, y],
                    cur_px: [x + 3.0 + 0.01 * (k % 7) as f64, y - 25.0],
                });
            }
            obs.residual_sigma_px = [0.3, 0.4];
            obs.update_disparity_stats();
            let out = est.step(
                0,
                &StepInput {
                    prev: frame(i),
                    cur: frame(i + 1),
                    observation: Ok(obs),
                },
            );
            assert_eq!(out.status, vouch::core::StepStatus::Updated);
        };
        for i in 0..3 {
            run(&mut est, &mut obs, i);
        }
        let before = ALLOCS.load(Ordering::SeqCst);
        for i in 3..50 {
            run(&mut est, &mut obs, i);
        }
        let after = ALLOCS.load(Ordering::SeqCst);
        assert_eq!(
            after - before,
            0,
            "{model:?}: {} heap allocations in 47 steps",
            after - before
        );
    }
}
