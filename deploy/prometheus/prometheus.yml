# Prometheus scrape config for the sagmcs metrics endpoint (`sagmcs train` / `sagmcs serve`,
# default 127.0.0.1:9100). Run from the repository root:
#   prometheus --config.file deploy/prometheus/prometheus.yml
# then open http://127.0.0.1:9090. See README.md next to this file.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: sagmcs
    scrape_interval: 5s
    scrape_timeout: 4s
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:9100"]
  # On Kubernetes (deploy/kuberay/*.yaml) point it at the Service instead, e.g.
  #     - targets: ["sagmcs.default.svc:9100"]        # raycluster.yaml
  #     - targets: ["sagmcs-train.default.svc:9100"]  # rayjob.yaml
  # or rely on the head pods' prometheus.io/scrape annotations with kubernetes_sd_configs.
