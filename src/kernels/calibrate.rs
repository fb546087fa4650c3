//! Choosing a conv layer's algorithm by timing every candidate on the CPU
//! that will run it.
//!
//! The cost rules of [`Conv1dAlgorithm::choose`] and
//! [`Conv3x3Algorithm::choose`] are fits to one machine's benches; a short
//! measurement at load time ([`Selection::Measure`]) replaces them where the
//! caller wants the choice right on its own CPU, thread count and batch. The
//! rule stays the default: it is deterministic (the same file gives the
//! same kernels, hence the same bits, on every machine of a kernel path),
//! while a measured choice can differ between two loads.
//!
//! A candidate is timed on the layer's real call (shape, steps, live input
//! steps, first output step; image size for a 3x3) with placeholder
//! weights: every algorithm's time is independent of the values.

use std::time::Instant;

use crate::error::Result;
use crate::kernels::algorithm::{Conv1dAlgorithm, Conv3x3Algorithm, Conv3x3Args};
use crate::kernels::buffer::AlignedBuffer;
use crate::kernels::conv1d::{Conv1dArgs, Conv1dShape, SeqLayout};
use crate::kernels::conv2d::{Conv2dShape, ImageLayout};
use crate::kernels::isa::Isa;
use crate::kernels::parallel::ThreadPool;
use crate::kernels::tile::Activation;
use crate::kernels::toom_conv1d::ToomCost;

/// Untimed calls before the timed ones (page faults, caches, the pool's
/// threads waking).
const WARMUP_CALLS: usize = 3;
/// Timed calls per candidate; the median is kept.
const TIMED_CALLS: usize = 9;
/// Another algorithm replaces the rule's only when at least this much
/// faster, so that timing noise does not flip a choice between loads.
const MIN_GAIN: f64 = 0.05;

/// How a network chooses each conv layer's algorithm when it is built.
#[derive(Clone, Copy, Debug, Default)]
pub enum Selection<'a> {
    /// The cost rules: deterministic, no time spent at load.
    #[default]
    Rule,
    /// Every candidate timed on `pool` at the call size the network will
    /// run; the fastest kept (the rule's unless another is 5% faster).
    Measure {
        /// The pool the network will run on (its thread count matters).
        pool: &'a ThreadPool,
        /// Windows or images per call: 1 for the robot.
        batch: usize,
        /// Agents per window: an agent-frame IA-TCNN runs one sequence per
        /// agent (`batch * agents` a call); the scene frame ignores it.
        agents: usize,
    },
    /// Every causal Conv1D layer runs this algorithm whatever the rule says
    /// (the 3x3 convs follow the rule): to check each algorithm against the
    /// goldens, or to time one end to end.
    Conv1dPinned(Conv1dAlgorithm),
}

/// One candidate's median time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timing<A> {
    /// The algorithm timed.
    pub algorithm: A,
    /// Median over the timed calls, in microseconds.
    pub median_us: f64,
}

/// How one layer's algorithm was chosen.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerChoice<A> {
    /// The algorithm the layer runs.
    pub chosen: A,
    /// What the cost rule picks.
    pub by_rule: A,
    /// Every candidate's time, when measured (empty under the rule).
    pub timings: Vec<Timing<A>>,
    /// Threads of the measurement (0 under the rule).
    pub threads: usize,
    /// Sequences or images per timed call (0 under the rule).
    pub batch: usize,
}

impl<A: Copy + PartialEq> LayerChoice<A> {
    /// The rule's choice, unmeasured.
    pub fn rule(by_rule: A) -> Self {
        LayerChoice {
            chosen: by_rule,
            by_rule,
            timings: Vec::new(),
            threads: 0,
            batch: 0,
        }
    }

    /// The fastest of `timings`, or the rule's choice where nothing beats it
    /// by [`MIN_GAIN`].
    fn measured(by_rule: A, timings: Vec<Timing<A>>, threads: usize, batch: usize) -> Self {
        let rule_us = timings
            .iter()
            .find(|t| t.algorithm == by_rule)
            .map_or(f64::INFINITY, |t| t.median_us);
        let fastest = timings
            .iter()
            .min_by(|a, b| a.median_us.total_cmp(&b.median_us))
            .copied();
        let chosen = match fastest {
            Some(f) if f.median_us < rule_us * (1.0 - MIN_GAIN) => f.algorithm,
            _ => by_rule,
        };
        LayerChoice {
            chosen,
            by_rule,
            timings,
            threads,
            batch,
        }
    }
}

/// One causal Conv1D layer's call, as its network makes it.
#[derive(Clone, Copy, Debug)]
pub struct Conv1dCall {
    /// Sequences per call (what the rule weighs, and timed with this many).
    pub sequences: usize,
    /// The layer.
    pub shape: Conv1dShape,
    /// Steps per sequence.
    pub len: usize,
    /// Input steps `in_valid..` are zero and skipped.
    pub in_valid: usize,
    /// First output step computed.
    pub out_start: usize,
}

impl Conv1dCall {
    /// The layer's algorithm on `isa` by `selection`.
    pub fn choose(
        self,
        isa: Isa,
        selection: Selection<'_>,
    ) -> Result<LayerChoice<Conv1dAlgorithm>> {
        let cost = ToomCost::of(self.shape, self.len, self.in_valid, self.out_start);
        let by_rule = Conv1dAlgorithm::choose(&cost, self.sequences);
        let pool = match selection {
            Selection::Measure { pool, .. } => pool,
            Selection::Conv1dPinned(chosen) => {
                return Ok(LayerChoice {
                    chosen,
                    ..LayerChoice::rule(by_rule)
                });
            }
            Selection::Rule => return Ok(LayerChoice::rule(by_rule)),
        };
        let batch = self.sequences.max(1);
        let shape = self.shape;
        let weight = placeholder(shape.c_out * shape.c_in * shape.kernel);
        let bias = placeholder(shape.c_out);
        let in_layout = SeqLayout::dense(batch, self.len, shape.c_in);
        let out_layout = SeqLayout::dense(batch, self.len - self.out_start, shape.c_out);
        let input = AlignedBuffer::from_slice(&placeholder(in_layout.buffer_len()));
        let mut output = AlignedBuffer::zeros(out_layout.buffer_len());
        let mut timings = Vec::with_capacity(Conv1dAlgorithm::ALL.len());
        for algorithm in Conv1dAlgorithm::ALL {
            let conv = algorithm.pack(isa, shape, &weight, &bias)?;
            let mut scratch = conv.scratch(batch, self.len);
            let median_us = median_call_us(|| {
                conv.run(
                    pool,
                    Conv1dArgs {
                        input: &input,
                        in_layout,
                        in_valid: self.in_valid,
                        output: &mut output,
                        out_layout,
                        out_start: self.out_start,
                        residual: None,
                        activation: Activation::Tanh,
                    },
                    &mut scratch,
                )
            })?;
            timings.push(Timing {
                algorithm,
                median_us,
            });
        }
        Ok(LayerChoice::measured(
            by_rule,
            timings,
            pool.threads(),
            batch,
        ))
    }
}

/// One 3x3 Conv2D's call: the conv and its input image size.
#[derive(Clone, Copy, Debug)]
pub struct Conv3x3Call {
    /// The conv (3x3, any stride).
    pub shape: Conv2dShape,
    /// Input height and width.
    pub hw: (usize, usize),
}

impl Conv3x3Call {
    /// The conv's algorithm on `isa` by `selection` (only the algorithms
    /// that support its shape are timed).
    pub fn choose(
        self,
        isa: Isa,
        selection: Selection<'_>,
    ) -> Result<LayerChoice<Conv3x3Algorithm>> {
        let by_rule = Conv3x3Algorithm::choose(self.shape, self.hw);
        let Selection::Measure { pool, batch, .. } = selection else {
            return Ok(LayerChoice::rule(by_rule));
        };
        let batch = batch.max(1);
        let shape = self.shape;
        let (h, w) = self.hw;
        let Some((oh, ow)) = shape.out_size(h, w) else {
            return Ok(LayerChoice::rule(by_rule));
        };
        let weight = placeholder(shape.c_out * shape.c_in * shape.kh * shape.kw);
        let bias = placeholder(shape.c_out);
        let in_layout = ImageLayout::bordered(batch, h, w, shape.c_in, shape.pad);
        let out_layout = ImageLayout::dense(batch, oh, ow, shape.c_out);
        let input = AlignedBuffer::from_slice(&placeholder(in_layout.buffer_len()));
        let mut output = AlignedBuffer::zeros(out_layout.buffer_len());
        let mut timings = Vec::with_capacity(Conv3x3Algorithm::ALL.len());
        for algorithm in Conv3x3Algorithm::ALL {
            if !algorithm.supports(shape) {
                continue;
            }
            let conv = algorithm.pack(isa, shape, &weight, Some(&bias))?;
            let mut scratch = AlignedBuffer::zeros(conv.scratch_len(batch, h, w, pool.threads()));
            let median_us = median_call_us(|| {
                conv.run(
                    pool,
                    Conv3x3Args {
                        input: &input,
                        in_layout,
                        output: &mut output,
                        out_layout,
                        activation: Activation::Relu,
                        scratch: &mut scratch,
                    },
                )
            })?;
            timings.push(Timing {
                algorithm,
                median_us,
            });
        }
        Ok(LayerChoice::measured(
            by_rule,
            timings,
            pool.threads(),
            batch,
        ))
    }
}

/// Small values that vary (denormal-free: an all-zero input could take a
/// path that real data does not).
fn placeholder(len: usize) -> Vec<f32> {
    (0..len)
        .map(|i| ((i % 97) as f32 - 48.0) * (1.0 / 512.0))
        .collect()
}

/// The median wall time of `call` over [`TIMED_CALLS`] calls after
/// [`WARMUP_CALLS`], in microseconds.
fn median_call_us(mut call: impl FnMut() -> Result<()>) -> Result<f64> {
    for _ in 0..WARMUP_CALLS {
        call()?;
    }
    let mut us = Vec::with_capacity(TIMED_CALLS);
    for _ in 0..TIMED_CALLS {
        let start = Instant::now();
        call()?;
        us.push(start.elapsed().as_secs_f64() * 1e6);
    }
    us.sort_by(f64::total_cmp);
    Ok(us[TIMED_CALLS / 2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn measured_choice_keeps_the_rule_within_the_margin() {
        let t = |algorithm, median_us| Timing {
            algorithm,
            median_us,
        };
        use crate::kernels::toom_conv1d::ToomBlock::{Four, Three};
        use Conv1dAlgorithm::Direct;
        let rule = Conv1dAlgorithm::Toom(Four);
        // 3% faster: noise, the rule's choice stays.
        let c = LayerChoice::measured(
            rule,
            vec![
                t(Direct, 100.0),
                t(rule, 100.0),
                t(Conv1dAlgorithm::Toom(Three), 97.0),
            ],
            1,
            1,
        );
        assert_eq!(c.chosen, rule);
        // 10% faster: taken.
        let c = LayerChoice::measured(
            rule,
            vec![
                t(Direct, 90.0),
                t(rule, 100.0),
                t(Conv1dAlgorithm::Toom(Three), 97.0),
            ],
            1,
            1,
        );
        assert_eq!(c.chosen, Direct);
        assert_eq!(c.by_rule, rule);
    }

    #[test]
    fn every_candidate_is_timed_and_the_rule_is_the_default() {
        let isa = Isa::detect();
        let pool = ThreadPool::new(1).unwrap();
        let call = Conv1dCall {
            sequences: 2,
            shape: Conv1dShape {
                c_in: 16,
                c_out: 16,
                kernel: 8,
                dilation: 2,
            },
            len: 20,
            in_valid: 8,
            out_start: 8,
        };
        let rule = call.choose(isa, Selection::Rule).unwrap();
        assert!(rule.timings.is_empty());
        assert_eq!(rule.chosen, rule.by_rule);
        let measured = call
            .choose(
                isa,
                Selection::Measure {
                    pool: &pool,
                    batch: 2,
                    agents: 1,
                },
            )
            .unwrap();
        assert_eq!(measured.by_rule, rule.by_rule);
        let timed: Vec<_> = measured.timings.iter().map(|t| t.algorithm).collect();
        assert_eq!(timed, Conv1dAlgorithm::ALL);
        assert!(measured.timings.iter().all(|t| t.median_us > 0.0));
        assert_eq!((measured.threads, measured.batch), (1, 2));

        let call = Conv3x3Call {
            shape: Conv2dShape::square(8, 8, 3, 1, 1),
            hw: (12, 12),
        };
        let measured = call
            .choose(
                isa,
                Selection::Measure {
                    pool: &pool,
                    batch: 1,
                    agents: 1,
                },
            )
            .unwrap();
        assert_eq!(measured.timings.len(), Conv3x3Algorithm::ALL.len());
        // A stride-2 conv has no Winograd candidate.
        let call = Conv3x3Call {
            shape: Conv2dShape::square(8, 8, 3, 2, 1),
            hw: (12, 12),
        };
        let measured = call
            .choose(
                isa,
                Selection::Measure {
                    pool: &pool,
                    batch: 1,
                    agents: 1,
                },
            )
            .unwrap();
        let timed: Vec<_> = measured.timings.iter().map(|t| t.algorithm).collect();
        assert_eq!(timed, [Conv3x3Algorithm::Direct]);
    }
}
