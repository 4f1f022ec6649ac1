//! `Env::step` and `Env::reset` must not allocate once warmed up (the hot loop of training).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use lfrl_sim::{ArenaSpec, Env, N_ACTIONS, SimConfig};

struct CountingAllocator;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn run(env: &mut Env, steps: usize) {
    for index in 0..steps {
        let step = env.step((index * 7 + index / 3) % N_ACTIONS);
        if step.terminated || step.truncated {
            env.reset(None);
        }
    }
}

#[test]
fn step_and_reset_do_not_allocate() {
    let modes = ArenaSpec::builtin_names().iter().map(|name| (*name, false)).chain([("office", true), ("env2", true)]);
    for (name, waypoints) in modes {
        let config = SimConfig { laser_noise_std: 0.01, waypoints, ..SimConfig::default() };
        let mut env = Env::new(ArenaSpec::builtin(name).unwrap(), config).unwrap();
        run(&mut env, 2_000); // warm-up: workspace buffers reach their size
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        run(&mut env, 20_000);
        env.reset(Some(3));
        run(&mut env, 1_000);
        let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
        assert_eq!(allocations, 0, "{name} (waypoints {waypoints}): {allocations} allocations in 21000 steps");
    }
}
