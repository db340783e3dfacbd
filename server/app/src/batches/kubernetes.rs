//! Kubernetes export (DESIGN §7): a batch (or a spec) as one Indexed Job, built from the typed
//! API structs of `k8s-openapi`. Pod N runs `hrl-server run --spec … --index
//! $(JOB_COMPLETION_INDEX) --library-dir … --out …` in the server's image, reading the spec and
//! the library from an S3-compatible store and writing its outcome there (one PUT, all or
//! nothing). The export uploads the spec and the library (content-addressed by sha256) first,
//! so the manifest is ready for `kubectl apply -f`.

use std::collections::BTreeMap;

use k8s_openapi::api::batch::v1::{Job, JobSpec};
use k8s_openapi::api::core::v1::{
    Container, EnvFromSource, EnvVar, EnvVarSource, ObjectFieldSelector, PodSpec, PodTemplateSpec,
    ResourceRequirements, SecretEnvSource,
};
use k8s_openapi::apimachinery::pkg::api::resource::Quantity;
use k8s_openapi::apimachinery::pkg::apis::meta::v1::ObjectMeta;
use serde::{Deserialize, Serialize};

use crate::error::ServerError;
use crate::store::s3::S3Url;

/// The environment variable an Indexed Job's pods get their index from.
pub const INDEX_ENV: &str = "JOB_COMPLETION_INDEX";

/// `batches.kubernetes`: how `hrl batch export --kubernetes` writes a Job.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KubernetesConfig {
    /// The image the pods run (the server's image, `hrl-server` as its entrypoint).
    pub image: String,
    /// `s3://bucket/prefix` where the export puts specs and libraries and the pods write their
    /// outcomes. Required for an export.
    pub store: Option<String>,
    /// The Job's namespace; absent: the one `kubectl` uses.
    pub namespace: Option<String>,
    /// Pods at once (`parallelism`); absent: `batches.max_concurrent_runs`.
    pub parallelism: Option<u32>,
    /// CPU request and limit per pod (a run is single-threaded).
    pub cpu_per_run: String,
    /// Memory request and limit per pod.
    pub mem_per_run: String,
    /// Retries of one index before it counts as failed (`backoffLimitPerIndex`).
    pub backoff_limit_per_index: u32,
    /// A Secret with the pods' S3 settings (`AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`,
    /// `AWS_REGION`, `AWS_ENDPOINT_URL`, ...), passed as environment (`envFrom`).
    pub credentials_secret: String,
    /// Seconds a finished Job stays before Kubernetes deletes it.
    pub ttl_seconds_after_finished: u32,
}

impl Default for KubernetesConfig {
    fn default() -> Self {
        Self {
            image: "hrl-server:latest".into(),
            store: None,
            namespace: None,
            parallelism: None,
            cpu_per_run: "1".into(),
            mem_per_run: "2Gi".into(),
            backoff_limit_per_index: 2,
            credentials_secret: "hrl-s3".into(),
            ttl_seconds_after_finished: 86_400,
        }
    }
}

/// Where one exported batch lives in the store.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportLayout {
    /// The batch (or spec) name the Job is called after.
    pub name: String,
    /// The spec, as submitted.
    pub spec: S3Url,
    /// The library, under its sha256.
    pub library: S3Url,
    /// The outcomes: `<results>/<index>.json`.
    pub results: S3Url,
}

impl ExportLayout {
    /// `<store>/batches/<name>/spec.json`, `<store>/libraries/<sha256>`,
    /// `<store>/batches/<name>/results/`.
    pub fn new(store: &S3Url, name: &str, library_sha256: &str) -> Self {
        let batch = store.join(&format!("batches/{name}"));
        Self {
            name: name.to_owned(),
            spec: batch.join("spec.json"),
            library: store.join(&format!("libraries/{library_sha256}")),
            results: batch.join("results"),
        }
    }
}

/// The Indexed Job that runs `runs` runs as laid out in `layout`, `parallelism` at once; the
/// pods expand the spec with `max_runs_per_batch` as the server did.
pub fn indexed_job(
    cfg: &KubernetesConfig,
    layout: &ExportLayout,
    runs: u32,
    parallelism: u32,
    max_runs_per_batch: usize,
) -> Result<Job, ServerError> {
    let runs = i32::try_from(runs)
        .map_err(|_| ServerError::invalid("runs", format!("{runs} is more than a Job can hold")))?;
    let as_i32 = |v: u32| i32::try_from(v).unwrap_or(i32::MAX);
    let labels = BTreeMap::from([
        ("app.kubernetes.io/name".to_owned(), "hrl".to_owned()),
        ("hrl.dev/batch".to_owned(), layout.name.clone()),
    ]);
    let index = format!("$({INDEX_ENV})");
    let resources: BTreeMap<String, Quantity> = BTreeMap::from([
        ("cpu".to_owned(), Quantity(cfg.cpu_per_run.clone())),
        ("memory".to_owned(), Quantity(cfg.mem_per_run.clone())),
    ]);
    let container = Container {
        name: "run".into(),
        image: Some(cfg.image.clone()),
        args: Some(vec![
            "run".into(),
            "--spec".into(),
            layout.spec.to_string(),
            "--index".into(),
            index.clone(),
            "--library-dir".into(),
            layout.library.to_string(),
            "--out".into(),
            format!("{}/{index}.json", layout.results),
        ]),
        // Declared so that `$(JOB_COMPLETION_INDEX)` in the args expands (the Job controller
        // sets the same value from this annotation).
        env: Some(vec![
            EnvVar {
                name: INDEX_ENV.into(),
                value_from: Some(EnvVarSource {
                    field_ref: Some(ObjectFieldSelector {
                        field_path:
                            "metadata.annotations['batch.kubernetes.io/job-completion-index']"
                                .into(),
                        ..ObjectFieldSelector::default()
                    }),
                    ..EnvVarSource::default()
                }),
                ..EnvVar::default()
            },
            EnvVar {
                name: "HRL__BATCHES__MAX_RUNS_PER_BATCH".into(),
                value: Some(max_runs_per_batch.to_string()),
                ..EnvVar::default()
            },
        ]),
        env_from: Some(vec![EnvFromSource {
            secret_ref: Some(SecretEnvSource {
                name: cfg.credentials_secret.clone(),
                ..SecretEnvSource::default()
            }),
            ..EnvFromSource::default()
        }]),
        resources: Some(ResourceRequirements {
            requests: Some(resources.clone()),
            limits: Some(resources),
            ..ResourceRequirements::default()
        }),
        ..Container::default()
    };
    Ok(Job {
        metadata: ObjectMeta {
            name: Some(format!("hrl-{}", layout.name)),
            namespace: cfg.namespace.clone(),
            labels: Some(labels.clone()),
            ..ObjectMeta::default()
        },
        spec: Some(JobSpec {
            completion_mode: Some("Indexed".into()),
            completions: Some(runs),
            parallelism: Some(as_i32(parallelism.max(1)).min(runs.max(1))),
            backoff_limit_per_index: Some(as_i32(cfg.backoff_limit_per_index)),
            // Every index runs to its own end: one failed run does not stop the others.
            max_failed_indexes: Some(runs),
            ttl_seconds_after_finished: Some(as_i32(cfg.ttl_seconds_after_finished)),
            template: PodTemplateSpec {
                metadata: Some(ObjectMeta {
                    labels: Some(labels),
                    ..ObjectMeta::default()
                }),
                spec: Some(PodSpec {
                    restart_policy: Some("Never".into()),
                    containers: vec![container],
                    ..PodSpec::default()
                }),
            },
            ..JobSpec::default()
        }),
        ..Job::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> ExportLayout {
        let store = S3Url::parse("s3://lab/hrl")
            .and_then(Result::ok)
            .unwrap_or_else(|| panic!("url"));
        ExportLayout::new(&store, "batch-1", "ab12")
    }

    #[test]
    fn the_job_round_trips_through_the_typed_structs() {
        let job = indexed_job(&KubernetesConfig::default(), &layout(), 40, 8, 1000)
            .unwrap_or_else(|e| panic!("{e}"));
        let json = serde_json::to_string_pretty(&job).unwrap_or_else(|e| panic!("{e}"));
        let back: Job = serde_json::from_str(&json).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back, job);
        let v: serde_json::Value = serde_json::from_str(&json).unwrap_or_default();
        assert_eq!(v["apiVersion"], "batch/v1");
        assert_eq!(v["kind"], "Job");
        assert_eq!(v["spec"]["completionMode"], "Indexed");
        assert_eq!(v["spec"]["completions"], 40);
        assert_eq!(v["spec"]["parallelism"], 8);
        let args = &v["spec"]["template"]["spec"]["containers"][0]["args"];
        assert_eq!(args[2], "s3://lab/hrl/batches/batch-1/spec.json");
        assert_eq!(args[4], "$(JOB_COMPLETION_INDEX)");
        assert_eq!(args[6], "s3://lab/hrl/libraries/ab12");
        assert_eq!(
            args[8],
            "s3://lab/hrl/batches/batch-1/results/$(JOB_COMPLETION_INDEX).json"
        );
    }

    #[test]
    fn parallelism_never_exceeds_the_runs() {
        let job = indexed_job(&KubernetesConfig::default(), &layout(), 3, 64, 1000)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(job.spec.and_then(|s| s.parallelism), Some(3));
    }
}
