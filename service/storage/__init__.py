"""Content-addressed blob storage behind one small interface (local directory today, S3 later)."""
