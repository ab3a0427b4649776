# A plant station: PostgreSQL, the REST API and the technician wizard, from one image.
version: "3.8"

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: hvi
      POSTGRES_PASSWORD: hvi
      POSTGRES_DB: hvi
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U hvi -d hvi"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    build: .
    image: hvi-station:latest
    environment:
      DATABASE_URL: postgresql+psycopg://hvi:hvi@postgres:5432/hvi
    command: ["sh", "-c", "hvi migrate && hvi serve --host 0.0.0.0 --port 8000"]
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health')"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped

  wizard:
    image: hvi-station:latest
    environment:
      HVI_API_URL: http://api:8000
    command: ["hvi", "wizard", "--host", "0.0.0.0", "--port", "8080", "--api-url", "http://api:8000"]
    ports:
      - "127.0.0.1:8080:8080"
    depends_on:
      api:
        condition: service_healthy
    restart: unless-stopped

volumes:
  pgdata:
