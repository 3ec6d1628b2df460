"""Episodes: upload, metadata, metrics, listing and download."""
