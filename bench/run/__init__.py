"""``shapebench run``: validate and plan (:mod:`.plan`), fit and run the cells
(:mod:`.worker`, :mod:`.runner`), the run directory on disk (:mod:`.results`), the
progress line (:mod:`.progress`), optional datasets (:mod:`.availability`) and what a run
records of the machine (:mod:`.environment`)."""
