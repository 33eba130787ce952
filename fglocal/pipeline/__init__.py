"""The one pipeline, problem -> result, as stages: initialize -> search -> refine -> reject
outliers -> noise level -> observability -> alternatives -> uncertainty -> status
(:func:`fglocal.pipeline.solve.solve_rigid`)."""
