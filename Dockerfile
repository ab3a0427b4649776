# The station's image: the REST API and the wizard run from it (docker-compose.yml).
FROM python:3.11.7-slim-bookworm
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app
COPY requirements.lock ./
RUN pip install --no-cache-dir -r requirements.lock
COPY pyproject.toml README.md ./
COPY backend ./backend
COPY db ./db
COPY frontend ./frontend
RUN pip install --no-cache-dir --no-deps --no-build-isolation -e .
RUN useradd --create-home station
USER station
EXPOSE 8000 8080
CMD ["hvi", "serve", "--host", "0.0.0.0", "--port", "8000"]
