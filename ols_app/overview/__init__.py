"""Overview back end (no Qt): station registry, fusion, tasking and handoff, recording, outputs."""
