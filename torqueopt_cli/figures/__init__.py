"""The figures: the paper's kinds of figures from results, and what they are drawn with.

* `plots`: the entry points, every figure of a results directory or a tree of them
  (`plot_results`, `plot_tree`; `draw_runs` for runs already loaded).
* `runs`: what a figure needs from a results folder (`Run`: a time series, the joint
  limits, the scenario's settings).
* `scenario`: the figures of one scenario (path, errors, joints, rates, torques, dual).
* `comparison`: the joint comparison of runs that differ in their joint limits (Fig 9).
* `curves` and `layout`: how a method's curve is drawn and thinned; the panels, ranges,
  legends, titles and layout every figure shares, and the PNG and PDF files.
* `speed_accuracy`: the speed–accuracy picture of runs with accuracy profiles.
* `palette`, `style`, `options`: each method's colour and label, the screen and print
  styles, and the command-line options that set them.
"""
