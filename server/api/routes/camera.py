"""`GET /api/camera` (intrinsics) and `GET /api/camera/frame.jpg` (the newest frame)."""

from __future__ import annotations

from fastapi import APIRouter, Response

from server.api.deps import DriverDep, StreamDep
from server.api.models import Camera
from server.errors import DriverError

router = APIRouter(prefix="/camera", tags=["camera"])


@router.get("")
def camera_info(driver: DriverDep) -> Camera:
    return Camera(**driver.camera_info.as_dict())


@router.get(
    "/frame.jpg",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}, "description": "The newest frame"}},
)
def camera_frame(driver: DriverDep, stream: StreamDep) -> Response:
    # A plain `def`: the JPEG encoding runs in FastAPI's thread pool.
    frame = driver.latest_frame()
    if frame is None:
        raise DriverError(
            "no camera frame yet: the driver has not rendered one; retry shortly", code="no_frame"
        )
    return Response(
        stream.jpeg.encode(frame),
        media_type="image/jpeg",
        headers={
            "Cache-Control": "no-store",
            "X-Frame-Seq": str(frame.seq),
            "X-Frame-Stamp-S": f"{frame.stamp_s:.6f}",
        },
    )
