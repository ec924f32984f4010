"""pandapower's side of the pipeline: the net's tables to the islanded ppc / ppci
(:mod:`~pp_islanded.ppc.pd2ppc`, pandapower's own builders without a slack) and the one
island finder on the net's tables (:mod:`~pp_islanded.ppc.islands`)."""
