from shapespace.cli import main

raise SystemExit(main())
