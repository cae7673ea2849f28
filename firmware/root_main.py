from ergofw.main import main

main()
