"""Category priors and instance beliefs: built in the priors issue."""
