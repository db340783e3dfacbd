//! What a client submits: explicit runs and/or a grid of tasks x overrides x seeds, expanded
//! into checked task specs.

use hrl_agent::tasks::{Overrides, TaskName, TaskSpec};
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;

use crate::bounds::{Limits, compact_json, len_u64};
use crate::error::ServerError;
use crate::store::batches::Backend;
use crate::videos::{VideoRequest, VideoSpec};

/// Seeds of a grid: a count N (seeds 0..N) or an explicit list.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Seeds {
    /// Seeds 0, 1, ..., N-1.
    Count(u64),
    /// These seeds, in order.
    List(Vec<u64>),
}

impl Default for Seeds {
    fn default() -> Self {
        Self::Count(1)
    }
}

impl Seeds {
    fn len(&self) -> u64 {
        match self {
            Self::Count(n) => *n,
            Self::List(l) => l.len() as u64,
        }
    }

    fn iter(&self) -> Box<dyn Iterator<Item = u64> + '_> {
        match self {
            Self::Count(n) => Box::new(0..*n),
            Self::List(l) => Box::new(l.iter().copied()),
        }
    }
}

/// A grid of runs: every task × overrides × seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// Task names (`free_space`, `waypoints`, `cross_fixed`, `cross_random`, `skull_random`,
    /// `complex`, `maze`).
    pub tasks: Vec<TaskName>,
    /// A count N (seeds 0..N) or a list of seeds (default: 1, i.e. seed 0).
    #[serde(default)]
    pub seeds: Seeds,
    /// Override sets, each merged over the task's default config; every set makes its own
    /// runs. Empty (the default) means one run set with no overrides.
    #[serde(default)]
    pub overrides: Vec<Overrides>,
}

impl GridSpec {
    /// The override sets a grid crosses with its tasks and seeds: one empty set when none
    /// are given.
    fn override_sets(&self) -> std::borrow::Cow<'_, [Overrides]> {
        if self.overrides.is_empty() {
            std::borrow::Cow::Owned(vec![Overrides::new()])
        } else {
            std::borrow::Cow::Borrowed(&self.overrides)
        }
    }
}

/// A batch as submitted (SubmitBatch's `spec_json`, `hrl batch submit FILE`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct BatchSpec {
    /// A name for people (listed with the batch).
    #[serde(default)]
    pub name: String,
    /// The library every run uses: an id (`lib-...`) or a library name (the newest usable one
    /// of that name). Absent: each run uses the newest usable library with its task's gear.
    #[serde(default)]
    pub library: Option<String>,
    /// Explicit runs (first in the batch's run order).
    #[serde(default)]
    pub runs: Vec<TaskSpec>,
    /// A grid expanded after `runs`: task-major, then override set, then seed.
    #[serde(default)]
    pub grid: Option<GridSpec>,
    /// Where the runs execute: `local` (the server's threads) or `slurm` (a job array).
    /// Absent: `batches.backend`.
    #[serde(default)]
    pub backend: Option<Backend>,
    /// Videos of the runs (the local backend only), e.g. `{"camera": "top", "stride": 4,
    /// "runs": [0, 1]}`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub video: Option<BatchVideo>,
    /// The limits the batch was accepted under, written by the server into the spec file a
    /// cluster task reads (never sent by a client), so that a node checks each run against
    /// them rather than against its own defaults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub server_limits: Option<ServerLimits>,
}

/// Videos of a batch's runs: each filmed run gets one from its first step (a run longer than
/// `agents.max_video_frames` frames keeps its first frames and counts the rest as left out).
/// Batch runs draw no overlay: the graph a task builds stays inside the task.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BatchVideo {
    /// `top` (default), `track`, `gymnasium` or a camera the model names.
    pub camera: String,
    /// Pixels, even; 0: 480.
    pub width: u32,
    /// Pixels, even; 0: 480.
    pub height: u32,
    /// Playback frames per second; 0: 30.
    pub fps: u32,
    /// A frame every `stride` environment steps; 0: 2.
    pub stride: u32,
    /// The runs to film, by index; absent: every run.
    pub runs: Option<Vec<u32>>,
}

impl BatchVideo {
    /// The video of run `index` (None if it is not filmed), checked against `limits`.
    pub fn for_run(&self, index: u32, limits: &Limits) -> Result<Option<VideoSpec>, ServerError> {
        if self.runs.as_ref().is_some_and(|r| !r.contains(&index)) {
            return Ok(None);
        }
        self.spec(limits).map(Some)
    }

    fn spec(&self, limits: &Limits) -> Result<VideoSpec, ServerError> {
        let request = VideoRequest {
            camera: self.camera.clone(),
            width: self.width,
            height: self.height,
            fps: self.fps,
            stride: self.stride,
            no_overlay: true,
        };
        VideoSpec::resolve(&request, limits, "spec_json.video")
    }

    /// Checks the options and that every filmed run exists among `runs` runs.
    fn check(&self, runs: usize, limits: &Limits) -> Result<(), ServerError> {
        self.spec(limits)?;
        if let Some(i) = self
            .runs
            .iter()
            .flatten()
            .find(|&&i| usize::try_from(i).map_or(true, |i| i >= runs))
        {
            return Err(ServerError::invalid(
                "spec_json.video.runs",
                format!("run {i} does not exist: the batch has {runs} runs (0..{runs})"),
            ));
        }
        Ok(())
    }
}

/// The server's limits as a cluster task needs them (see [`BatchSpec::server_limits`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServerLimits {
    /// `limits` of the server's config.
    pub limits: Limits,
    /// `batches.max_runs_per_batch` of the server's config.
    pub max_runs_per_batch: usize,
}

/// The stored spec `spec_json` with the server's limits in it, for a cluster task's spec file.
pub fn with_server_limits(
    spec_json: &str,
    limits: &Limits,
    max_runs_per_batch: usize,
) -> Result<String, ServerError> {
    let store = |e: serde_json::Error| ServerError::Store(format!("a stored batch spec: {e}"));
    let mut spec: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(spec_json).map_err(store)?;
    let server = ServerLimits {
        limits: limits.clone(),
        max_runs_per_batch,
    };
    spec.insert(
        "server_limits".to_owned(),
        serde_json::to_value(server).map_err(store)?,
    );
    serde_json::to_string(&spec).map_err(store)
}

/// Where an expanded run came from, for error messages.
fn origin(spec: &BatchSpec, index: usize) -> String {
    if index < spec.runs.len() {
        return format!("spec_json.runs[{index}]");
    }
    let Some(grid) = &spec.grid else {
        return format!("run {index}");
    };
    let k = (index - spec.runs.len()) as u64;
    let seeds = grid.seeds.len().max(1);
    let sets = grid.overrides.len().max(1) as u64;
    let task = k / (seeds * sets);
    let set = k / seeds % sets;
    let mut at = format!("spec_json.grid (run {index}: tasks[{task}]");
    if !grid.overrides.is_empty() {
        at.push_str(&format!(", overrides[{set}]"));
    }
    at.push_str(&format!(", seeds[{}])", k % seeds));
    at
}

fn too_many_runs(n: u64, max_runs: usize) -> ServerError {
    ServerError::LimitExceeded {
        message: format!(
            "the batch expands to {n} runs, above the limit of {max_runs} \
             (batches.max_runs_per_batch); split it into smaller batches"
        ),
    }
}

/// Counts the bytes written to it, so that a spec's serialised size is known without
/// holding its text.
struct ByteCount(u64);

impl std::io::Write for ByteCount {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0 = self.0.saturating_add(len_u64(buf.len()));
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl BatchSpec {
    /// Parses a spec; a bad one is INVALID_ARGUMENT naming the field's path
    /// (`spec_json.runs[2].task: unknown variant ...`).
    pub fn parse(json: &str) -> Result<Self, ServerError> {
        if json.trim().is_empty() {
            return Err(ServerError::invalid(
                "spec_json",
                "is empty; send a batch spec such as {\"grid\": {\"tasks\": [\"free_space\"], \
                 \"seeds\": 3}}",
            ));
        }
        let de = &mut serde_json::Deserializer::from_str(json);
        let mut spec = serde_path_to_error::deserialize::<_, Self>(de).map_err(|e| {
            let path = e.path().to_string();
            let field = if path == "." || path.is_empty() {
                "spec_json".to_owned()
            } else {
                format!("spec_json.{path}")
            };
            let mut reason = e.into_inner().to_string();
            if field.ends_with(".seeds") {
                reason = format!(
                    "{reason}; seeds is a count N (seeds 0..N) or a list of seeds, e.g. 5 or \
                     [0, 7, 42]"
                );
            }
            ServerError::invalid(field, reason)
        })?;
        // Overrides keep their text as sent: without its whitespace, as the runs store it.
        let grid = spec.grid.iter_mut().flat_map(|g| g.overrides.iter_mut());
        for set in spec.runs.iter_mut().map(|r| &mut r.overrides).chain(grid) {
            for value in set.values_mut() {
                if value.get().contains(char::is_whitespace) {
                    *value = RawValue::from_string(compact_json(value.get()))
                        .map_err(|e| ServerError::Store(format!("compacting an override: {e}")))?;
                }
            }
        }
        Ok(spec)
    }

    /// Refuses a spec with more than `max_runs` explicit runs from its text, before
    /// [`BatchSpec::parse`] makes a task spec of each (about 50 bytes for a run's 30).
    pub fn check_explicit_runs(json: &str, max_runs: usize) -> Result<(), ServerError> {
        #[derive(Deserialize)]
        struct Runs {
            #[serde(default)]
            runs: Vec<serde::de::IgnoredAny>,
        }
        // A spec that does not parse is left to `parse`, which names the field.
        let n = serde_json::from_str::<Runs>(json).map_or(0, |r| r.runs.len());
        if n > max_runs {
            return Err(too_many_runs(len_u64(n), max_runs));
        }
        Ok(())
    }

    /// The number of runs the spec expands to (computed, not expanded).
    pub fn run_count(&self) -> u64 {
        let grid = self.grid.as_ref().map_or(0, |g| {
            (g.tasks.len() as u64)
                .saturating_mul(g.overrides.len().max(1) as u64)
                .saturating_mul(g.seeds.len())
        });
        (self.runs.len() as u64).saturating_add(grid)
    }

    /// A spec as a client sent it: [`BatchSpec::server_limits`] is the server's to write.
    pub fn check_from_client(&self) -> Result<(), ServerError> {
        if self.server_limits.is_some() {
            return Err(ServerError::invalid(
                "spec_json.server_limits",
                "is written by the server into the spec files of its cluster tasks; remove it",
            ));
        }
        Ok(())
    }

    /// An upper bound on the bytes the runs' specs take once expanded (each run stores its
    /// task, seed and overrides), computed without expanding the grid: each of its task ×
    /// override pairs is serialised once, with the widest seed, and counted once per seed.
    fn runs_bytes(&self) -> u64 {
        let size = |run: &TaskSpec| {
            let mut counted = ByteCount(0);
            serde_json::to_writer(&mut counted, run).map_or(0, |()| counted.0)
        };
        let mut total = self.runs.iter().map(size).fold(0, u64::saturating_add);
        if let Some(grid) = &self.grid {
            let seeds = grid.seeds.len();
            for task in &grid.tasks {
                for set in grid.override_sets().iter() {
                    let widest = TaskSpec {
                        task: *task,
                        seed: u64::MAX,
                        overrides: set.clone(),
                    };
                    total = total.saturating_add(size(&widest).saturating_mul(seeds));
                }
            }
        }
        total
    }

    /// Every run in order: `runs`, then the grid (task-major, then override set, then seed).
    /// More than `max_runs` is LIMIT_EXCEEDED (checked before expanding); no runs, or a run
    /// that does not validate, is INVALID_ARGUMENT naming the run and the field.
    /// Each run's sizes and the batch's names are checked against `limits`.
    pub fn expand(&self, max_runs: usize, limits: &Limits) -> Result<Vec<TaskSpec>, ServerError> {
        limits.check_name("spec_json.name", &self.name)?;
        if let Some(library) = &self.library {
            limits.check_name("spec_json.library", library)?;
        }
        let n = self.run_count();
        if n > len_u64(max_runs) {
            return Err(too_many_runs(n, max_runs));
        }
        if n == 0 {
            return Err(ServerError::invalid(
                "spec_json",
                "the batch has no runs: give \"runs\" (a list of {\"task\", \"seed\", \
                 \"overrides\"}) or a \"grid\" with at least one task and one seed",
            ));
        }
        let bytes = self.runs_bytes();
        if bytes > len_u64(limits.max_batch_bytes) {
            return Err(ServerError::LimitExceeded {
                message: format!(
                    "the batch's runs add up to {bytes} bytes of run specs (task, seed and \
                     overrides, once per run), above the limit of {} (limits.max_batch_bytes); \
                     use fewer seeds or smaller overrides, or split it into several batches",
                    limits.max_batch_bytes
                ),
            });
        }
        if let Some(video) = &self.video {
            video.check(usize::try_from(n).unwrap_or(usize::MAX), limits)?;
        }
        // Limits first: they count long lists in their text, before validation parses them.
        // The explicit runs are checked before they are copied. A run's checks do not depend
        // on its seed, so a grid's task × override pair is checked once, as its first seed.
        let check = |i: usize, run: &TaskSpec| {
            limits.check_task(&origin(self, i), run)?;
            run.validate()
                .map_err(|e| ServerError::invalid(origin(self, i), e.to_string()))
        };
        for (i, run) in self.runs.iter().enumerate() {
            check(i, run)?;
        }
        let mut out = self.runs.clone();
        if let Some(grid) = &self.grid {
            let sets = grid.override_sets();
            for task in &grid.tasks {
                for set in sets.iter() {
                    let first = out.len();
                    for seed in grid.seeds.iter() {
                        out.push(TaskSpec {
                            task: *task,
                            seed,
                            overrides: set.clone(),
                        });
                    }
                    if let Some(run) = out.get(first) {
                        check(first, run)?;
                    }
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batches::run_of_spec;

    #[test]
    fn explicit_runs_are_counted_in_the_text() {
        let run = r#"{"task": "free_space", "seed": 0}"#;
        let json = format!(r#"{{"name": "n", "runs": [{run}, {run}, {run}]}}"#);
        assert!(BatchSpec::check_explicit_runs(&json, 3).is_ok());
        match BatchSpec::check_explicit_runs(&json, 2) {
            Err(ServerError::LimitExceeded { message }) => {
                assert!(message.contains("expands to 3 runs"), "{message}");
            }
            other => panic!("expected LimitExceeded, got {other:?}"),
        }
        // Left to `parse`, which names what is wrong.
        assert!(BatchSpec::check_explicit_runs("{\"runs\": 3", 2).is_ok());
    }

    #[test]
    fn grid_expands_in_order_with_limits() {
        let spec = BatchSpec::parse(
            r#"{"name": "g", "runs": [{"task": "free_space", "seed": 9}],
                "grid": {"tasks": ["free_space", "waypoints"], "seeds": [3, 4],
                         "overrides": [{}, {"gear": 150}]}}"#,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(spec.run_count(), 9);
        assert!(matches!(
            spec.expand(8, &Limits::default()),
            Err(ServerError::LimitExceeded { message }) if message.contains("9 runs")
                && message.contains("batches.max_runs_per_batch")
        ));
        let runs = spec
            .expand(9, &Limits::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let got: Vec<(TaskName, u64, usize)> = runs
            .iter()
            .map(|r| (r.task, r.seed, r.overrides.len()))
            .collect();
        use TaskName::{FreeSpace, Waypoints};
        assert_eq!(
            got,
            [
                (FreeSpace, 9, 0),
                (FreeSpace, 3, 0),
                (FreeSpace, 4, 0),
                (FreeSpace, 3, 1),
                (FreeSpace, 4, 1),
                (Waypoints, 3, 0),
                (Waypoints, 4, 0),
                (Waypoints, 3, 1),
                (Waypoints, 4, 1),
            ]
        );
        assert_eq!(origin(&spec, 0), "spec_json.runs[0]");
        assert_eq!(
            origin(&spec, 4),
            "spec_json.grid (run 4: tasks[0], overrides[1], seeds[1])"
        );
        let n =
            BatchSpec::parse(r#"{"grid": {"tasks": ["maze"], "seeds": 4}}"#).map(|s| s.run_count());
        assert_eq!(n.ok(), Some(4));
    }

    #[test]
    fn bad_specs_name_the_field() {
        let field = |json: &str| match BatchSpec::parse(json)
            .and_then(|s| s.expand(100, &Limits::default()))
        {
            Err(ServerError::InvalidArgument { field, reason }) => format!("{field}: {reason}"),
            other => panic!("{other:?}"),
        };
        let e =
            field(r#"{"runs": [{"task": "free_space", "seed": 0}, {"task": "nope", "seed": 1}]}"#);
        assert!(
            e.starts_with("spec_json.runs[1].task: unknown variant `nope`"),
            "{e}"
        );
        let e = field(r#"{"grid": {"tasks": ["free_space"]}, "colour": 1}"#);
        assert!(e.contains("colour"), "{e}");
        let e = field(r#"{"grid": {"tasks": ["free_space"], "seeds": "x"}}"#);
        assert!(
            e.starts_with("spec_json.grid.seeds") && e.contains("count N"),
            "{e}"
        );
        let e = field(r#"{"name": "empty"}"#);
        assert!(e.contains("no runs"), "{e}");
        let e = field("");
        assert!(e.starts_with("spec_json: is empty"), "{e}");
        let e = field(
            r#"{"runs": [{"task": "free_space", "seed": 0, "overrides": {"no_such_key": 1}}]}"#,
        );
        assert!(
            e.starts_with("spec_json.runs[0]:") && e.contains("no_such_key"),
            "{e}"
        );
        assert!(matches!(
            run_of_spec(
                r#"{"grid": {"tasks": ["free_space"], "seeds": 2}}"#,
                2,
                10,
                &Limits::default()
            ),
            Err(ServerError::InvalidArgument { field, .. }) if field == "--index"
        ));
    }
}
