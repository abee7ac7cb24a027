"""Comparison reports: summary frames in, Markdown, LaTeX or tidy CSV tables out.

Everything here is a pure function of the summary frame(s) read by
`store.readers.read_summary`; the command line glue lives in `cli.compare`. The modules, from
the inputs to the text: `gather` (combine the inputs, warn when they mix set-ups),
`selection` (check what is asked for), `metrics` (what is reported and how), `numbers`
and `status` (how values and runs are written), `aggregates`, `ranking` (best values,
values relative to a baseline), `tables` (the table model every format shares),
`markdown`, `latex`, `tidy` (CSV), and `compare` (the whole comparison in one format);
`method_looks` reads the colours and labels a config gives its methods.

Conventions (stated once, used by every format):

* Metric units come from `store.schema.SUMMARY_COLUMNS`; tables show them scaled by
  `DISPLAY_UNITS` (m → mm, m/s² → mm/s²; µs, N·m, J·s, rad kept) with
  `SIGNIFICANT` significant figures. The tidy CSV keeps SI units and full
  precision.
* Which way is better is declared once per metric in `METRICS`; the best value
  (lower, or higher for ``min_limit_margin_rad``) is set in bold. Values equal
  to the best at the displayed precision are all bold (ties).
* A run whose status is not ``ok`` is shown as its status and failure time,
  e.g. ``infeasible @ 3.26 s``, never as numbers, and never competes for best.
* Aggregates per method across scenarios follow qpbenchmark: success rate and
  shifted geometric means normalised to the best method (see `aggregates`).
"""
