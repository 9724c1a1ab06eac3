"""``python -m trajstab_ros.bench``: the benchmark (``bench.cli``)."""
from trajstab_ros.bench.cli import main

raise SystemExit(main())
