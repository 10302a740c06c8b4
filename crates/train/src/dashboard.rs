//! burn's terminal dashboard (burn-train's TUI renderer) driven by
//! [`crate::Trainer`]'s loop: loss and learning rate per step, the task's
//! validation metrics per epoch, epoch and step progress, and its quit key.
//!
//! The renderer is burn-train's [`TuiMetricsRendererWrapper`]; this module
//! only translates the loop's events into its calls. Lines the loop would
//! print (epoch summaries, warnings) go to the dashboard's status line and
//! are printed to standard error once it closes, so they stay in the
//! terminal's scrollback.

use std::collections::BTreeMap;
use std::sync::Arc;

use burn_train::Interrupter;
use burn_train::metric::{
    MetricAttributes, MetricDefinition, MetricEntry, MetricId, NumericAttributes, NumericEntry,
    SerializedEntry,
};
use burn_train::renderer::tui::TuiMetricsRendererWrapper;
use burn_train::renderer::{MetricState, MetricsRenderer};

/// The training loss, as the dashboard names it.
pub const LOSS: &str = "Loss";
/// The learning rate, as the dashboard names it.
pub const LEARNING_RATE: &str = "Learning rate";

/// The dashboard of one run.
pub struct Dashboard {
    renderer: Box<dyn MetricsRenderer>,
    interrupter: Interrupter,
    ids: BTreeMap<String, MetricId>,
    lines: Vec<String>,
    items_per_step: usize,
    epoch_loss: (f64, usize),
}

impl std::fmt::Debug for Dashboard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dashboard")
            .field("metrics", &self.ids.keys().collect::<Vec<_>>())
            .finish_non_exhaustive()
    }
}

impl Dashboard {
    /// Opens burn's terminal dashboard (takes over the terminal until
    /// [`Self::finish`]) for a run of `epochs` epochs that starts after
    /// `epochs_done`; `label` names the run.
    pub fn open(epochs: usize, epochs_done: usize, label: &str) -> Self {
        let interrupter = Interrupter::new();
        let checkpoint = (epochs_done > 0).then_some(epochs_done);
        let renderer = TuiMetricsRendererWrapper::new(interrupter.clone(), checkpoint);
        Self::with_renderer(Box::new(renderer), interrupter, epochs, epochs_done, label)
    }

    /// Drives any burn-train renderer (tests record the calls).
    pub fn with_renderer(
        mut renderer: Box<dyn MetricsRenderer>,
        interrupter: Interrupter,
        epochs: usize,
        epochs_done: usize,
        label: &str,
    ) -> Self {
        // burn's protocol (its learner's event processor): `start` takes the
        // first epoch to run, 1-based; `update_epoch(e)` after epoch `e`
        // moves to `e + 1`. The TUI's progress arithmetic underflows (a
        // panic in its render thread) when the current epoch is 0.
        renderer.start(epochs, epochs_done + 1, None, Some(label));
        let mut d = Self {
            renderer,
            interrupter,
            ids: BTreeMap::new(),
            lines: Vec::new(),
            items_per_step: 1,
            epoch_loss: (0.0, 0),
        };
        d.register(LOSS, false, None);
        d.register(LEARNING_RATE, false, None);
        d
    }

    fn register(&mut self, name: &str, higher_is_better: bool, unit: Option<&str>) -> MetricId {
        if let Some(id) = self.ids.get(name) {
            return id.clone();
        }
        let id = MetricId::new(Arc::new(name.to_string()));
        self.renderer.register_metric(MetricDefinition {
            metric_id: id.clone(),
            name: Arc::new(name.to_string()),
            description: None,
            attributes: MetricAttributes::Numeric(NumericAttributes {
                unit: unit.map(str::to_string),
                higher_is_better,
            }),
        });
        self.ids.insert(name.to_string(), id.clone());
        id
    }

    fn numeric(id: MetricId, formatted: String, value: f64) -> MetricState {
        MetricState::Numeric(
            MetricEntry::new(id, SerializedEntry::new(formatted, value.to_string())),
            Some(NumericEntry::Value(value)),
        )
    }

    /// Epoch `epoch` starts: `steps` steps of `batch_size` samples.
    pub fn start_epoch(&mut self, steps: usize, batch_size: usize) {
        self.items_per_step = batch_size;
        self.epoch_loss = (0.0, 0);
        self.renderer.start_split("train", steps * batch_size);
    }

    /// Step `index` (from 0) of the epoch finished with `loss` (`None` =
    /// non-finite, skipped) at learning rate `lr`.
    pub fn step(&mut self, index: usize, loss: Option<f64>, lr: f64) {
        self.renderer
            .update_split((index + 1) * self.items_per_step);
        if let Some(l) = loss {
            self.epoch_loss.0 += l;
            self.epoch_loss.1 += 1;
            let mean = self.epoch_loss.0 / self.epoch_loss.1 as f64;
            let id = self.register(LOSS, false, None);
            self.renderer.update_train(Self::numeric(
                id,
                format!("epoch {mean:.4} - batch {l:.4}"),
                l,
            ));
        }
        let id = self.register(LEARNING_RATE, false, None);
        self.renderer
            .update_train(Self::numeric(id, format!("{lr:.3e}"), lr));
    }

    /// The epoch ended with validation metrics `valid` (names as the task
    /// gives them; `selection` = the metric that picks the best checkpoint
    /// and whether higher is better).
    pub fn end_epoch(
        &mut self,
        epoch: usize,
        valid: &BTreeMap<String, f64>,
        selection: Option<(&str, bool)>,
    ) {
        self.renderer.end_split();
        if !valid.is_empty() {
            self.renderer.start_split("valid", 1);
            for (name, &v) in valid {
                // The selection metric says which way is better; of the
                // others, losses fall and scores rise.
                let higher = match selection {
                    Some((s, h)) if s == name => h,
                    _ => !name.contains("loss"),
                };
                let id = self.register(name, higher, None);
                self.renderer
                    .update_valid(Self::numeric(id, format!("{v:.4}"), v));
            }
            self.renderer.update_split(1);
            self.renderer.end_split();
        }
        self.renderer.update_epoch(epoch);
    }

    /// A line the plain reporter would print: shown in the dashboard's status
    /// and printed to standard error after it closes.
    pub fn line(&mut self, text: &str) {
        self.renderer.log_event_training(text.to_string());
        self.lines.push(text.to_string());
    }

    /// Whether the user asked to stop (the dashboard's quit key).
    pub fn should_stop(&self) -> bool {
        self.interrupter.should_stop()
    }

    /// Closes the dashboard and returns the lines it held back.
    pub fn finish(mut self) -> Vec<String> {
        self.renderer.end();
        // The summary burn's learner would print; the run directory holds ours.
        let _ = self.renderer.on_train_end(None);
        std::mem::take(&mut self.lines)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn_train::logger::{EvaluationProgressLogger, TrainingProgressLogger};
    use burn_train::renderer::{
        EvaluationName, MetricsRendererEvaluation, MetricsRendererTraining,
    };
    use std::sync::Mutex;

    /// Records every call as a line, naming metrics by their registration.
    #[derive(Clone, Default)]
    struct Recorder {
        calls: Arc<Mutex<Vec<String>>>,
        names: Arc<Mutex<Vec<(MetricId, String)>>>,
    }

    impl Recorder {
        fn push(&self, s: String) {
            self.calls.lock().unwrap().push(s);
        }

        fn value(&self, state: &MetricState) -> String {
            let (entry, v) = match state {
                MetricState::Numeric(e, v) => (e, v.as_ref().map(|v| v.current())),
                MetricState::Generic(e) => (e, None),
            };
            let names = self.names.lock().unwrap();
            let name = names
                .iter()
                .find(|(id, _)| *id == entry.metric_id)
                .map_or("unregistered", |(_, n)| n.as_str());
            format!("{name}={}", v.map_or("-".into(), |v| v.to_string()))
        }
    }

    impl TrainingProgressLogger for Recorder {
        fn start(&mut self, e: usize, s: usize, _: Option<usize>, l: Option<&str>) {
            self.push(format!("start {e} {s} {}", l.unwrap_or("")));
        }
        fn update_epoch(&mut self, epoch: usize) {
            self.push(format!("epoch {epoch}"));
        }
        fn start_split(&mut self, split: &str, items: usize) {
            self.push(format!("split {split} {items}"));
        }
        fn update_split(&mut self, items: usize) {
            self.push(format!("items {items}"));
        }
        fn end_split(&mut self) {
            self.push("end split".into());
        }
        fn end(&mut self) {
            self.push("end".into());
        }
        fn log_event_training(&mut self, event: String) {
            self.push(format!("event {event}"));
        }
    }
    impl EvaluationProgressLogger for Recorder {
        fn start_global_progress(&mut self, _: usize) {}
        fn start_test(&mut self, _: &str, _: usize) {}
        fn update_test_progress(&mut self, _: usize) {}
        fn end_test(&mut self) {}
        fn end_global_progress(&mut self) {}
        fn log_event_evaluation(&mut self, _: String) {}
    }
    impl MetricsRendererTraining for Recorder {
        fn update_train(&mut self, state: MetricState) {
            self.push(format!("train {}", self.value(&state)));
        }
        fn update_valid(&mut self, state: MetricState) {
            self.push(format!("valid {}", self.value(&state)));
        }
        fn on_train_end(
            &mut self,
            _: Option<burn_train::LearnerSummary>,
        ) -> Result<(), Box<dyn std::error::Error>> {
            self.push("train end".into());
            Ok(())
        }
    }
    impl MetricsRendererEvaluation for Recorder {
        fn update_test(&mut self, _: EvaluationName, _: MetricState) {}
    }
    impl MetricsRenderer for Recorder {
        fn manual_close(&mut self) {}
        fn register_metric(&mut self, d: MetricDefinition) {
            let higher = match d.attributes {
                MetricAttributes::Numeric(a) => a.higher_is_better,
                MetricAttributes::None => false,
            };
            self.push(format!("register {} higher={higher}", d.name));
            self.names
                .lock()
                .unwrap()
                .push((d.metric_id, d.name.to_string()));
        }
    }

    #[test]
    fn loop_events_become_renderer_calls() {
        let rec = Recorder::default();
        let interrupter = Interrupter::new();
        let mut d = Dashboard::with_renderer(
            Box::new(rec.clone()),
            interrupter.clone(),
            3,
            1,
            "rgbd-classifier",
        );
        d.start_epoch(2, 8);
        d.step(0, Some(2.0), 1e-3);
        d.step(1, None, 1e-3);
        d.line("warning: step 4 skipped");
        let valid = BTreeMap::from([("accuracy".to_string(), 0.5), ("loss".to_string(), 1.5)]);
        d.end_epoch(2, &valid, Some(("accuracy", true)));
        assert!(!d.should_stop());
        interrupter.stop(Some("quit key"));
        assert!(d.should_stop());
        assert_eq!(d.finish(), vec!["warning: step 4 skipped".to_string()]);
        let calls = rec.calls.lock().unwrap().clone();
        let expected = [
            "start 3 2 rgbd-classifier",
            "register Loss higher=false",
            "register Learning rate higher=false",
            "split train 16",
            "items 8",
            "train Loss=2",
            "train Learning rate=0.001",
            "items 16",
            "train Learning rate=0.001",
            "event warning: step 4 skipped",
            "end split",
            "split valid 1",
            "register accuracy higher=true",
            "valid accuracy=0.5",
            "register loss higher=false",
            "valid loss=1.5",
            "items 1",
            "end split",
            "epoch 2",
            "end",
            "train end",
        ];
        assert_eq!(calls, expected);
    }
}
