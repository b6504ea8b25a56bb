"""The bottom layer: the plugin model (:mod:`.plugins`), configuration keys
(:mod:`.schema`), conformance results (:mod:`.checks`), confined paths, the umask and file
hashes (:mod:`.paths`), and where tasks run (:mod:`.parallel`). No module here imports
another layer of shapebench."""
