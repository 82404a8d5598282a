from setuptools import find_packages, setup

PACKAGE = "ff_shutdown"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Force-feedback cell team",
    maintainer_email="ffcell@example.com",
    description="Orderly stop of the cell's node processes: signals set a flag the main loop "
                "polls, and a time limit on the clean-up.",
    license="Apache-2.0",
)
