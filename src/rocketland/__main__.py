from rocketland.cli import main

raise SystemExit(main())
