"""Feature extraction: pretrained text and image encoders (offline by default) and the cache."""
