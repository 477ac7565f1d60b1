"""Building the local datasets, checking their recorded hashes, reference scores."""
