"""The experiments: the method catalogue, the study (plan, Ray driver, report), its statistics, the plots
and the experts that record the demonstrations."""
