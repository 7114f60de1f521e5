"""The coordinator: durable work queue, blob store and survey orchestration."""
