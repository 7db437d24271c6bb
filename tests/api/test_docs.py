"""The OpenAPI page works offline and documents every route with its errors."""

from __future__ import annotations

import re

import httpx


def test_docs_page_loads_its_scripts_locally(anon: httpx.Client) -> None:
    page = anon.get("/docs")
    assert page.status_code == 200
    urls = re.findall(r"""(?:src|href|url)\s*[:=]\s*['"]([^'"]+)['"]""", page.text)
    assert urls and all(not u.startswith("http") for u in urls), urls
    for u in urls:
        if u.startswith("/docs-assets/"):
            assert anon.get(u).status_code == 200, u
    # Swagger UI 4 refuses FastAPI's OpenAPI 3.1 ("does not specify a valid version field").
    bundle = next(u for u in urls if u.endswith("swagger-ui-bundle.js"))
    version = re.search(r'PACKAGE_VERSION:"(\d+)\.(\d+)\.(\d+)"', anon.get(bundle).text)
    assert version and int(version[1]) >= 5, version
    assert anon.get("/openapi.json").json()["openapi"].startswith("3.1.")


def test_openapi_declares_the_bearer_token_on_every_protected_operation(anon: httpx.Client) -> None:
    spec = anon.get("/openapi.json").json()
    schemes = spec["components"]["securitySchemes"]
    assert len(schemes) == 1
    ((name, scheme),) = schemes.items()
    assert scheme["type"] == "http" and scheme["scheme"] == "bearer"
    operations = {
        (method.upper(), path): op
        for path, ops in spec["paths"].items()
        for method, op in ops.items()
    }
    assert len(operations) > 20
    assert "security" not in operations["GET", "/api/health"]
    for (method, path), op in operations.items():
        if (method, path) != ("GET", "/api/health"):
            assert op.get("security") == [{name: []}], (method, path)


def test_openapi_lists_every_route_with_its_error_shape(anon: httpx.Client) -> None:
    spec = anon.get("/openapi.json").json()
    paths = spec["paths"]
    for route in (
        "/api/scans",
        "/api/scans/{scan_id}/cloud.ply",
        "/api/grasps",
        "/api/grasps/{grasp_id}/approve",
        "/api/stop",
        "/api/stop/clear",
        "/api/jaw",
        "/api/arm/stow",
        "/api/arm/jog",
        "/api/sim/reset",
    ):
        assert route in paths, route
    approve = paths["/api/grasps/{grasp_id}/approve"]["post"]
    assert {"401", "404", "409", "422"} <= set(approve["responses"])
    assert "Error" in spec["components"]["schemas"]
    grasp = spec["components"]["schemas"]["GraspRequest"]
    assert {"scan_id", "p1", "p2", "width_m"} <= set(grasp["properties"])
