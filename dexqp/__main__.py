"""``python -m dexqp``: the ``dexqp`` command line (:mod:`dexqp.io.cli`)."""

from dexqp.io.cli import main

raise SystemExit(main())
