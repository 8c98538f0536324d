//! The loop budget of software adapters, in one place.
//!
//! llvmpipe and lavapipe (gallivm) count the iterations of every loop of one
//! shader invocation together and end all of them once the count reaches 65535
//! (`LP_MAX_TGSI_LOOP_ITERATIONS`), silently: the kernel finishes with partial
//! results and no error. Every kernel whose per-invocation trip count grows with
//! a shape computes that count on the host before it is recorded (a pure
//! `*_iterations` function in its `ops` module) and refuses shapes above
//! [`SOFTWARE_LOOP_BUDGET`] with [`Error::LoopBudget`]; FPS splits its steps over
//! dispatches instead. Hardware adapters have no such budget.

use super::{AdapterClass, Gpu};
use crate::error::{Error, Result};

/// Iterations after which llvmpipe / lavapipe end every loop of an invocation.
pub const SOFTWARE_LOOP_LIMIT: usize = 65_535;

/// Iterations mechknow lets one invocation run on a software adapter: the limit
/// less a margin for the few fixed-length loops the counts leave out.
pub const SOFTWARE_LOOP_BUDGET: usize = 60_000;

const _: () = assert!(SOFTWARE_LOOP_BUDGET < SOFTWARE_LOOP_LIMIT);

/// `Err(Error::LoopBudget)` naming `kernel`, the shape, the count and the budget
/// when `iterations > budget`. `shape` is only formatted on failure.
pub fn check(
    kernel: &'static str,
    shape: impl FnOnce() -> String,
    iterations: usize,
    budget: usize,
    adapter: &str,
) -> Result<()> {
    if iterations <= budget {
        return Ok(());
    }
    Err(Error::LoopBudget {
        kernel,
        shape: shape(),
        iterations,
        budget,
        adapter: adapter.to_string(),
    })
}

impl Gpu {
    /// The loop iterations one invocation may run here: [`SOFTWARE_LOOP_BUDGET`]
    /// on a software adapter (software kernel class, or a CPU device whatever
    /// kernels were forced), `None` on hardware.
    pub fn loop_budget(&self) -> Option<usize> {
        let software = self.info.class == AdapterClass::Software || self.info.device_type == "Cpu";
        software.then_some(SOFTWARE_LOOP_BUDGET)
    }

    /// [`check`] against this adapter's [`Gpu::loop_budget`] (always `Ok` on hardware).
    pub fn check_loops(
        &self,
        kernel: &'static str,
        shape: impl FnOnce() -> String,
        iterations: usize,
    ) -> Result<()> {
        match self.loop_budget() {
            Some(budget) => check(kernel, shape, iterations, budget, &self.info.name),
            None => Ok(()),
        }
    }
}

/// Test helper of the kernels' loop-budget edge tests: `iterations` passes the
/// software budget check, `over` is refused with [`Error::LoopBudget`] naming
/// `kernel`.
#[cfg(test)]
pub(crate) fn assert_budget_edge(kernel: &'static str, iterations: usize, over: usize) {
    assert!(
        iterations <= SOFTWARE_LOOP_BUDGET,
        "{kernel}: {iterations} at the edge"
    );
    let e = check(
        kernel,
        || "edge + 1".into(),
        over,
        SOFTWARE_LOOP_BUDGET,
        "lavapipe",
    )
    .unwrap_err();
    assert!(
        matches!(e, Error::LoopBudget { kernel: k, iterations: i, .. } if k == kernel && i == over),
        "{e}"
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_accepts_the_budget_and_names_kernel_shape_count_and_budget_above_it() {
        assert!(check("k", || unreachable!(), 60_000, 60_000, "a").is_ok());
        let e = check("three_nn", || "M = 9".into(), 60_001, 60_000, "llvmpipe").unwrap_err();
        assert!(matches!(
            e,
            Error::LoopBudget {
                iterations: 60_001,
                budget: 60_000,
                ..
            }
        ));
        let m = e.to_string();
        for want in ["three_nn", "M = 9", "60001", "60000", "llvmpipe", "65535"] {
            assert!(m.contains(want), "{want}: {m}");
        }
    }
}
