# The planning service image: the same image runs the API, the workers and the migrations
# (see docker-compose.yml for the commands).
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app
COPY . /app
# editable: `spiral-inspect migrate` finds alembic.ini and migrations/ in /app
RUN pip install -e .
EXPOSE 8000
CMD ["spiral-inspect", "serve", "--host", "0.0.0.0", "--port", "8000"]
