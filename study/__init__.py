"""The study: command-line interface and pipeline."""
