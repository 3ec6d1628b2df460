"""API keys with roles. Keys look like `wn_<id>_<secret>`; only a hash of the secret is stored."""
