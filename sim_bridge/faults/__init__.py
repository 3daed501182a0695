"""Fault injection for the full-stack SITL and for tests: a fault plan (`plan`), a lossy MAVLink link
(`link`), sensor faults on the Zenoh side (`sensors`), the vehicle's reaction to each fault (`reactions`)
and the runner that applies a plan to a running SITL (`runner`). docs/faults.md describes the plan."""
