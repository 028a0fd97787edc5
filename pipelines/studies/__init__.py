"""Studies beyond one experiment, on top of every other layer; none imports another, and of the
report only ``report.verdicts`` (the rules a claim is judged by)."""
