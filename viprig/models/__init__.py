"""Neural components of both stages (paper §3); no I/O, no global seeding."""
