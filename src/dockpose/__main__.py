from dockpose.cli.main import main

main()
