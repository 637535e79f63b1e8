"""MLflow: tracking URIs, tag keys, provenance, the tracker and the tuned-vs-default comparison."""
