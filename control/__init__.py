"""Systems and problems: the dynamics as plug-ins (:mod:`control.systems`), uncertainty
(:mod:`control.uncertainty`), the synthesis problem (:mod:`control.problem`) and problem files
(:mod:`control.files`)."""
