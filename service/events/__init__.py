"""Episode change events: written in the writer's transaction, streamed as server-sent events."""
