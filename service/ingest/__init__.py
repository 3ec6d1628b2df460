"""Upload: stream the body to a staged blob while hashing and checking the MCAP framing."""
