from setuptools import find_packages, setup

PACKAGE = "ff_cdr"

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
    description="The cell's header-stamped high-rate messages packed as and read from CDR "
                "with one struct call each (pure Python).",
    license="Apache-2.0",
)
