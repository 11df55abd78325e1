"""Flying one flight: the live loop, the step on the wire, provenance, summary, replay."""
