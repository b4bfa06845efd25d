"""The planning service's HTTP API (FastAPI). Never imports worker/: plans are enqueued by task name."""
