"""``python -m mjrescue.train.bench``: ``mjrescue bench`` (:func:`.suite.main`)."""

from .suite import main

raise SystemExit(main())
