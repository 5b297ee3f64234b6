"""Inspection: measuring scans against known artifacts (the precision evaluation, its reports, `lprf evaluate`,
the Evaluate service); alignment and deviation from CAD come next to it."""
