//! The planner thread: re-plans a path's braking limit when the control thread's controller
//! has identified more of the arm than SERD (an unknown payload, the joints' coupling). It
//! takes milliseconds and allocates, so it runs here, at normal priority, between two
//! wait-free queues.

use anyhow::Context;
use scarad_control::{Braking, BrakingReplan, ControllerConfig};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long the idle planner sleeps between looks at `stop`; the control thread wakes it
/// (`Thread::unpark`) when it pushes a request.
const IDLE: Duration = Duration::from_millis(100);

/// While the control thread has not taken the last answer: small against a braking.
const RETRY: Duration = Duration::from_millis(1);

/// Starts the planner thread; it returns when `stop` is set. The control thread unparks it
/// after each request it pushes.
pub fn spawn_planner(
    config: ControllerConfig,
    mut requests: rtrb::Consumer<BrakingReplan>,
    mut answers: rtrb::Producer<Braking>,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("planner".into())
        .spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let Ok(request) = requests.pop() else {
                    std::thread::park_timeout(IDLE);
                    continue;
                };
                let started = Instant::now();
                let braking = request.plan(&config);
                let correction = request.correction;
                match &braking.limit {
                    Ok(_) => tracing::info!(
                        "braking re-planned for an identified tip mass of {:.2} kg and coupling {:.3} kg m² in {:.1} ms",
                        correction.tip_mass_kg,
                        correction.coupling_kgm2,
                        started.elapsed().as_secs_f64() * 1e3
                    ),
                    Err(e) => tracing::warn!(
                        "the path cannot be braked on with an identified tip mass of {:.2} kg: {e}; stopping along it",
                        correction.tip_mass_kg
                    ),
                }
                // The control thread takes one answer per cycle and asks again only after it.
                while answers.push(braking).is_err() && !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(RETRY);
                }
            }
        })
        .context("spawning the planner thread")
}
