"""What is evaluated and how, above the components: the configuration's specs
(:mod:`.config`), the seed rule (:mod:`.seeds`), metrics and methods (:mod:`.metrics`,
:mod:`.builtin_metrics`, :mod:`.methods`), the named protocols (:mod:`.protocols`), one
pair's inputs (:mod:`.pair`), one cell's pairs and metrics (:mod:`.cell`), point-map files
(:mod:`.map_files`), scoring maps under a named protocol (:mod:`.map_scoring`) and a
cell's two stages, match then score (:mod:`.stages`)."""
