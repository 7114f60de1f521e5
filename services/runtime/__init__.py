"""Shared runtime of every firebim service: config, bus, queue, store, metrics, logs."""
