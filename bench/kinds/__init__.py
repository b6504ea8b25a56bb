"""The five kinds of component in one table (:mod:`.table`), their conformance suites
(:mod:`.conformance`; :mod:`.testing` for descriptors), the meshes those run on
(:mod:`.check_data`) and the package scaffold of ``shapebench new`` (:mod:`.scaffold`)."""
