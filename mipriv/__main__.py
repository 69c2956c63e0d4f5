from mipriv.cli import main

raise SystemExit(main())
