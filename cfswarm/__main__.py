from cfswarm.deploy.cli import main

raise SystemExit(main())
